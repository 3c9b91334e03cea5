"""Who may open the inspector: the page's host name, the websocket's origin and, where asked, a token.

viser has no notion of access, and any web page open in the user's browser can reach a loopback port.
So every HTTP request and websocket handshake that reaches viser's one listening socket is checked
first (`AccessPolicy.check`), inside viser's own request hook (`guarded_viser_server`): there is no
other socket to go around it.

- Host: the bound host, a loopback name (127.0.0.1, localhost, [::1]) or, bound to every interface,
  this machine's names and addresses, each with the port; else 403. Stops DNS rebinding, where a page
  of `evil.example` resolves its own name to 127.0.0.1.
- Origin: a websocket handshake from a browser page must come from the app's own origin (or one
  `--allow-origin` names); else 403. Stops a page of another site driving the app.
- Token (beyond loopback, or with `--require-token`): `?token=...` in the URL, or the cookie the first
  page load sets, which the page's websocket (whose URL has no query) sends back. A browser sends a
  cookie to every port of a host name, so the cookie holds not the token but an HMAC of it with this
  port: it opens this inspector only, and a service on another port that receives it learns nothing
  that opens another.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import hmac
import http
import io
import ipaddress
import secrets
import socket
import threading
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

import viser
import websockets
import websockets.asyncio.server
from websockets.http11 import Request, Response

from .viser_compat import route_server_serve

MIN_TOKEN_CHARS = 16
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
ALL_INTERFACES = ("0.0.0.0", "::", "")
DENIED_TOKEN = ("This OpenEMMA inspector needs the link with its access token: ask whoever started it, or copy "
                "the link printed in the terminal where it runs (http://HOST:PORT/?token=...).\n")
DENIED_HOST = ("This OpenEMMA inspector answers only under its own address ({where}); the request named the "
               "host {host!r}. Whoever started it can allow a reverse proxy with --allow-origin.\n")
DENIED_ORIGIN = ("A page of another site ({origin!r}) may not open this OpenEMMA inspector. Whoever started it "
                 "can allow a reverse proxy's origin with --allow-origin.\n")
# sent with every page and file: no other site may frame it, no address leaves in a Referer
PAGE_HEADERS = {"Content-Security-Policy": "frame-ancestors 'none'", "X-Frame-Options": "DENY",
                "Referrer-Policy": "no-referrer", "X-Content-Type-Options": "nosniff"}


def new_token() -> str:
    return secrets.token_urlsafe(18)


def check_token(token: str) -> str:
    """A token given on the command line, refused when short enough to guess."""
    if len(token) < MIN_TOKEN_CHARS or not token.isprintable() or any(c in token for c in " ;,\"\\"):
        raise ValueError(f"--token needs at least {MIN_TOKEN_CHARS} characters, without spaces, quotes, commas, "
                         "semicolons or backslashes (leave it out for a random one)")
    return token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def split_host(netloc: str) -> tuple[str, int | None] | None:
    """`host:port` of a Host header or an origin -> (host in lower case, port or None); None if malformed."""
    try:
        parts = urlsplit(f"//{netloc}")
        return (parts.hostname or "").lower(), parts.port
    except ValueError:
        return None


def machine_names() -> set[str]:
    """What this machine is called on its networks: its names and every interface's address."""
    import psutil
    names = {socket.gethostname().lower(), socket.getfqdn().lower()}
    for addresses in psutil.net_if_addrs().values():
        names.update(a.address.split("%")[0].lower() for a in addresses
                     if a.family in (socket.AF_INET, socket.AF_INET6))
    return names


@dataclasses.dataclass(frozen=True)
class AccessPolicy:
    """The checks of one inspector; `port` is the bound one (0 until viser has bound it)."""
    hosts: frozenset[str]                 # host names a request may name (lower case, without the port)
    origins: frozenset[str] = frozenset()  # extra origins (--allow-origin), e.g. "https://lab.example"
    token: str | None = None

    @classmethod
    def for_bind(cls, host: str, token: str | None = None, allow_origins: tuple[str, ...] = ()) -> AccessPolicy:
        hosts = set(LOOPBACK_NAMES)
        if host in ALL_INTERFACES:
            hosts |= machine_names()
        else:
            hosts.add(host.lower().strip("[]"))
        origins = frozenset(normal_origin(o) for o in allow_origins)
        return cls(frozenset(hosts), origins, token)

    def cookie_name(self, port: int) -> str:
        return f"openemma_inspector_{port}"

    def cookie_value(self, port: int) -> str:
        """The token bound to this port: a cookie a browser also sends to other ports opens only this one."""
        assert self.token is not None
        return hmac.new(self.token.encode(), f"openemma-inspector port {port}".encode(), hashlib.sha256).hexdigest()

    def host_allowed(self, host_header: str | None, port: int) -> bool:
        if host_header is None:
            return False
        if any(host_header.lower() == urlsplit(o).netloc for o in self.origins):
            return True  # a reverse proxy that passes its own Host on
        parsed = split_host(host_header)
        if parsed is None:
            return False
        name, given_port = parsed
        return name in self.hosts and (given_port == port or (given_port is None and port == 80))

    def origin_allowed(self, origin: str | None, port: int) -> bool:
        """A handshake without Origin comes from a program, not a page (browsers always send one): the
        token, where asked, decides for it as for anyone."""
        if origin is None:
            return True
        if origin in self.origins:
            return True
        parts = urlsplit(origin)
        return (parts.scheme in ("http", "https") and not parts.path and not parts.query
                and self.host_allowed(parts.netloc, port))

    def token_given(self, request: Request, port: int) -> str | None:
        """How the request carries the token: "query", "cookie", or None; "none needed" without a token."""
        if self.token is None:
            return "none needed"
        for given in parse_qs(urlsplit(request.path).query).get("token", []):
            if hmac.compare_digest(given.encode(), self.token.encode()):
                return "query"
        cookie = SimpleCookie()
        try:
            cookie.load(request.headers.get("Cookie", ""))
        except CookieError:
            return None
        morsel = cookie.get(self.cookie_name(port))
        if morsel is not None and hmac.compare_digest(morsel.value.encode(), self.cookie_value(port).encode()):
            return "cookie"
        return None

    def check(self, request: Request, port: int) -> tuple[http.HTTPStatus, str] | None:
        """Why this request is refused (status, text for the person), or None when it may pass."""
        headers = request.headers
        hosts, origins = headers.get_all("Host"), headers.get_all("Origin")
        if len(hosts) != 1 or not self.host_allowed(hosts[0], port):
            where = f"http://127.0.0.1:{port}"
            return http.HTTPStatus.FORBIDDEN, DENIED_HOST.format(where=where, host=", ".join(hosts))
        websocket = any(v.lower() == "websocket" for v in headers.get_all("Upgrade"))
        if websocket and (len(origins) > 1 or not self.origin_allowed(origins[0] if origins else None, port)):
            return http.HTTPStatus.FORBIDDEN, DENIED_ORIGIN.format(origin=", ".join(origins))
        if self.token_given(request, port) is None:
            return http.HTTPStatus.FORBIDDEN, DENIED_TOKEN
        return None

    def hook(self, inner):
        """viser's request hook `inner`, behind the checks; a passing page gets the port's cookie."""
        def process_request(connection, request: Request) -> Response | None:
            port = connection.local_address[1]
            refused = self.check(request, port)
            if refused is not None:
                status, text = refused
                response = connection.respond(status, text)
                response.headers.update(PAGE_HEADERS)
                return response
            response = inner(connection, request) if inner is not None else None
            if response is not None:
                response.headers.update(PAGE_HEADERS)
                if self.token is not None and self.token_given(request, port) == "query":
                    response.headers["Set-Cookie"] = (f"{self.cookie_name(port)}={self.cookie_value(port)}; "
                                                      "HttpOnly; SameSite=Strict; Path=/")
            return response
        return process_request


def normal_origin(origin: str) -> str:
    """`--allow-origin` as browsers write an origin: scheme://host[:port], no path."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/"):
        raise ValueError(f"--allow-origin {origin!r}: write the origin as a browser sends it, e.g. "
                         "https://lab.example.org or http://proxy.local:8443")
    return f"{parts.scheme}://{parts.netloc.lower()}"


# --- viser's request hook -----------------------------------------------------------------------------
# viser builds its websockets server with its own `process_request` (it serves the page from the same
# socket) and offers no way to add one: `viser_compat.route_server_serve` makes it start through
# `_guarded_serve`, which puts the pending policy's checks in front of viser's hook.
_pending: list[AccessPolicy] = []
_constructing = threading.Lock()


def _guarded_serve(handler, *args, process_request=None, **kwargs):
    if _pending:
        process_request = _pending[-1].hook(process_request)
    return websockets.asyncio.server.serve(handler, *args, process_request=process_request, **kwargs)


def guarded_viser_server(policy: AccessPolicy, host: str, port: int) -> viser.ViserServer:
    """A ViserServer on host:port whose every request and handshake `policy` checks first."""
    route_server_serve(_guarded_serve)
    with _constructing:
        _pending.append(policy)
        try:  # its banner would give a link without the token: openemma-inspector prints its own
            with contextlib.redirect_stdout(io.StringIO()):
                return viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            _pending.clear()
