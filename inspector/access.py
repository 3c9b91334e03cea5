"""A token in the link: who may open an inspector that listens beyond loopback.

viser has no notion of access. When the inspector is bound to another interface, viser listens
on a private loopback port and `TokenGate` answers on the public one: a request passes only when
its URL carries `?token=...` (the link printed at start) or its cookie does (set on the first
page load, so that the page's websocket, whose URL has no query, is let through too). Everything
that passes is relayed unchanged: the HTTP page and the websocket messages both ways.
"""
from __future__ import annotations

import asyncio
import hmac
import http
import secrets
import threading
import urllib.error
import urllib.request
from http.cookies import SimpleCookie
from urllib.parse import parse_qs, urlsplit

import websockets
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

COOKIE = "openemma_token"
DENIED = ("This OpenEMMA inspector needs the link with its access token: ask whoever started it, or copy the "
          "link printed in the terminal where it runs (http://HOST:PORT/?token=...).\n")
RELAYED_HEADERS = ("Content-Type", "Content-Encoding", "Content-Length")
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # viser's own limit (renders come back as large messages)


def new_token() -> str:
    return secrets.token_urlsafe(18)


class TokenGate:
    def __init__(self, host: str, port: int, inner_port: int, token: str):
        self.host, self.inner_port, self.token = host, inner_port, token
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Future | None = None
        self._error: BaseException | None = None
        self.port = port
        threading.Thread(target=self._run, args=(port,), daemon=True, name="token-gate").start()
        self._ready.wait(30)
        if self._error is not None:
            raise OSError(f"cannot listen on {host}:{port}: {self._error}")

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/?token={self.token}"

    # --- checks -------------------------------------------------------------------------------------
    def allowed(self, request: Request) -> bool:
        query = parse_qs(urlsplit(request.path).query).get("token", [])
        cookie = SimpleCookie(request.headers.get("Cookie", ""))
        given = [*query, *([cookie[COOKIE].value] if COOKIE in cookie else [])]
        return any(hmac.compare_digest(g.encode(), self.token.encode()) for g in given)

    async def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        if not self.allowed(request):
            return connection.respond(http.HTTPStatus.FORBIDDEN, DENIED)
        if request.headers.get("Upgrade", "").lower() == "websocket":
            return None  # the handshake goes on; `_relay` connects it to viser
        status, headers, body = await asyncio.to_thread(self._fetch, request)
        headers["Set-Cookie"] = f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"
        return Response(status, http.HTTPStatus(status).phrase, headers, body)

    def _fetch(self, request: Request) -> tuple[int, Headers, bytes]:
        inner = urllib.request.Request(f"http://127.0.0.1:{self.inner_port}{request.path}",
                                       headers={"Accept-Encoding": request.headers.get("Accept-Encoding", "")})
        try:
            with urllib.request.urlopen(inner, timeout=30) as resp:
                status, src, body = resp.status, resp.headers, resp.read()
        except urllib.error.HTTPError as exc:
            status, src, body = exc.code, exc.headers, exc.read()
        return status, Headers({k: src[k] for k in RELAYED_HEADERS if src.get(k) is not None}), body

    # --- relay --------------------------------------------------------------------------------------
    async def _relay(self, outer: ServerConnection) -> None:
        protocols = [outer.subprotocol] if outer.subprotocol else None
        async with connect(f"ws://127.0.0.1:{self.inner_port}", subprotocols=protocols,
                           max_size=MAX_MESSAGE_BYTES, compression=None) as inner:
            async def pump(src, dst) -> None:
                try:
                    async for message in src:
                        await dst.send(message)
                except websockets.ConnectionClosed:
                    pass
                finally:
                    await dst.close()

            await asyncio.gather(pump(outer, inner), pump(inner, outer))

    def _run(self, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._serve(port))

    async def _serve(self, port: int) -> None:
        self._stop = self._loop.create_future()
        try:
            server = await serve(self._relay, self.host, port, process_request=self._process_request,
                                 max_size=MAX_MESSAGE_BYTES, compression=None,
                                 select_subprotocol=lambda _, offered: next(
                                     (p for p in offered if p.startswith("viser-v")), None))
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        async with server:
            await self._stop

    def stop(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set_result, None)
