"""Who may open the inspector, attacked as the audit did: a socket without the token, a page of another
site, a rebinding host name, a cookie another port receives, a guessable token.

The checks are logic (`AccessPolicy`, tested here without a server); the wiring is tested on a real
`openemma-inspector` process (every socket it listens on is tried) and in Chromium (a page served from
another origin opens a websocket to the app).
"""
from __future__ import annotations

import http.server
import os
import re
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import psutil
import pytest
import tyro
import viser
from websockets.datastructures import Headers
from websockets.http11 import Request

from inspector.access import AccessPolicy, check_token
from inspector.app import InspectorArgs

from .browser import free_port, serve_inspector, wait_until

PORT = 8123


def request(path: str = "/", **headers: str) -> Request:
    return Request(path, Headers(headers))


# --- the checks, without a server ------------------------------------------------------------------
@pytest.mark.parametrize("host", ["127.0.0.1:8123", "localhost:8123", "[::1]:8123", "LOCALHOST:8123"])
def test_loopback_names_with_the_port_pass(host):
    assert AccessPolicy.for_bind("127.0.0.1").check(request(Host=host), PORT) is None


@pytest.mark.parametrize("host", ["evil.example:8123", "evil.example", "127.0.0.1:8124", "127.0.0.1",
                                  "127.0.0.2:8123", "localhost.evil.example:8123", "127.0.0.1:8123@evil",
                                  "[::1", ""])
def test_other_host_names_get_403(host):
    refused = AccessPolicy.for_bind("127.0.0.1").check(request(Host=host), PORT)
    assert refused is not None and refused[0] == 403 and "own address" in refused[1]


def test_a_request_without_a_host_or_with_two_is_refused():
    policy = AccessPolicy.for_bind("127.0.0.1")
    assert policy.check(request(), PORT)[0] == 403
    two = Headers([("Host", "127.0.0.1:8123"), ("Host", "evil.example")])
    assert policy.check(Request("/", two), PORT)[0] == 403
    two_origins = Headers([("Host", "127.0.0.1:8123"), ("Upgrade", "websocket"),
                           ("Origin", "http://127.0.0.1:8123"), ("Origin", "http://evil.example")])
    assert policy.check(Request("/", two_origins), PORT)[0] == 403


def test_a_websocket_from_another_origin_is_refused_and_one_from_the_app_passes():
    policy = AccessPolicy.for_bind("127.0.0.1")
    ws = {"Host": "127.0.0.1:8123", "Upgrade": "websocket"}
    for origin in ("http://127.0.0.2:8099", "http://evil.example", "null", "http://127.0.0.1:8124",
                   "http://127.0.0.1:8123/x", "file://", "chrome-extension://abc"):
        refused = policy.check(request(**ws, Origin=origin), PORT)
        assert refused is not None and refused[0] == 403 and "another site" in refused[1], origin
    for origin in ("http://127.0.0.1:8123", "http://localhost:8123", "http://[::1]:8123"):
        assert policy.check(request(**ws, Origin=origin), PORT) is None, origin
    assert policy.check(request(**ws), PORT) is None  # a program, not a page: browsers always send Origin


def test_allow_origin_lets_a_reverse_proxy_in_and_nobody_else():
    policy = AccessPolicy.for_bind("127.0.0.1", allow_origins=("https://Lab.Example.org",))
    ws = {"Upgrade": "websocket", "Origin": "https://lab.example.org"}
    assert policy.check(request(Host="lab.example.org", **ws), PORT) is None
    assert policy.check(request(Host="127.0.0.1:8123", **ws), PORT) is None
    assert policy.check(request(Host="lab.example.org", Upgrade="websocket", Origin="https://evil.example"),
                        PORT)[0] == 403
    with pytest.raises(ValueError, match="allow-origin"):
        AccessPolicy.for_bind("127.0.0.1", allow_origins=("lab.example.org/path",))


def test_the_token_passes_in_the_query_or_as_this_ports_cookie_only():
    policy = AccessPolicy.for_bind("127.0.0.1", token="t" * 24)
    host = {"Host": "127.0.0.1:8123"}
    assert policy.check(request("/", **host), PORT)[0] == 403
    assert policy.check(request("/?token=wrong", **host), PORT)[0] == 403
    assert policy.check(request("/?token=" + "t" * 24, **host), PORT) is None
    cookie = f"{policy.cookie_name(PORT)}={policy.cookie_value(PORT)}"
    assert policy.check(request("/", Cookie=cookie, **host), PORT) is None
    # the cookie is not the token, and the cookie of one port opens no other port
    assert "t" * 24 not in cookie
    other = {"Host": "127.0.0.1:9000", "Cookie": f"{policy.cookie_name(9000)}={policy.cookie_value(PORT)}"}
    assert policy.check(request("/", **other), 9000)[0] == 403
    assert policy.check(request("/", Cookie='bad"cookie; =;;', **host), PORT)[0] == 403


@pytest.mark.parametrize("token", ["x", "short-token", "a" * 15, "sixteen chars ok", "semi;colon-token-long"])
def test_guessable_or_malformed_tokens_are_refused(token):
    with pytest.raises(ValueError, match="at least 16 characters"):
        check_token(token)


def test_require_token_is_a_flag_as_the_readme_writes_it():
    assert tyro.cli(InspectorArgs, args=["--require-token"]).require_token is True
    assert tyro.cli(InspectorArgs, args=[]).require_token is False


# --- a real openemma-inspector process: every socket it listens on ---------------------------------
@pytest.fixture(scope="module")
def gated_process(demo_root, tmp_path_factory):
    """`openemma-inspector --require-token` in its own process, with the link it printed."""
    port = free_port()
    exe = Path(sys.executable).with_name("openemma-inspector")
    proc = subprocess.Popen([str(exe), "--dataroot", str(demo_root), "--port", str(port), "--require-token",
                             "--cache-dir", str(tmp_path_factory.mktemp("gated-cache"))],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    lines: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if "running at" in line:
                found.set()

    threading.Thread(target=read, daemon=True).start()
    try:
        if not found.wait(180):
            pytest.fail("openemma-inspector did not start:\n" + "".join(lines))
        link = re.search(r"(http://\S+\?token=\S+)", "".join(lines)).group(1)
        yield proc, port, link, lines
    finally:
        proc.terminate()
        proc.wait(30)


def listening_ports(pid: int) -> list[int]:
    return sorted({c.laddr.port for c in psutil.Process(pid).net_connections(kind="inet")
                   if c.status == psutil.CONN_LISTEN})


def status_of(url: str, **headers: str) -> int:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=30) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


def websocket_refusal(port: int, **headers: str) -> str | None:
    """None when viser's websocket opened, else why it did not."""
    import websockets.sync.client
    try:
        ws = websockets.sync.client.connect(f"ws://127.0.0.1:{port}", open_timeout=30,
                                            subprotocols=[f"viser-v{viser.__version__}"], additional_headers=headers)
    except Exception as exc:  # noqa: BLE001 - the refusal is what is tested
        return str(exc)
    ws.close()
    return None


def test_no_socket_of_the_process_serves_the_page_or_websocket_without_the_token(gated_process):
    proc, port, link, lines = gated_process
    ports = listening_ports(proc.pid)
    assert port in ports and "(viser)" not in "".join(lines)  # viser's banner would name a link without token
    for p in ports:
        for path in ("/", "/index.html", "/?token=wrong"):
            assert status_of(f"http://127.0.0.1:{p}{path}") == 403, (p, path)
        assert "403" in websocket_refusal(p), p
    assert status_of(link) == 200


def test_the_printed_link_sets_a_cookie_of_this_port_that_opens_the_websocket(gated_process):
    _, port, link, _ = gated_process
    with urllib.request.urlopen(link, timeout=30) as resp:
        cookie = resp.headers["Set-Cookie"]
        assert resp.headers["X-Frame-Options"] == "DENY" and "frame-ancestors 'none'" in \
            resp.headers["Content-Security-Policy"]
    name_value = cookie.split(";")[0]
    assert name_value.startswith(f"openemma_inspector_{port}=") and link.split("token=")[1] not in cookie
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    assert websocket_refusal(port, Cookie=name_value) is None
    assert status_of(link, Host=f"evil.example:{port}") == 403  # DNS rebinding, even with the token


# --- Chromium: a page of another origin opens a websocket to the default (loopback) app -------------
@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("access-cache"))


@pytest.fixture(scope="module")
def other_site(app):
    """A page on http://127.0.0.2:PORT (another origin) whose script opens the app's websocket."""
    app_port = app.server.get_port()
    page = f"""<html><body><script>
      window.result = null;
      const ws = new WebSocket("ws://127.0.0.1:{app_port}", ["viser-v{viser.__version__}"]);
      ws.onopen = () => {{ window.result = "open"; }};
      ws.onerror = () => {{ window.result = window.result || "error"; }};
      ws.onclose = () => {{ window.result = window.result || "closed"; }};
    </script>attacker page</body></html>""".encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args):
            pass

    httpd = http.server.ThreadingHTTPServer(("127.0.0.2", 0), Handler)
    threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True).start()
    yield f"http://127.0.0.2:{httpd.server_address[1]}/"
    httpd.shutdown()


def test_a_page_of_another_origin_cannot_open_the_apps_websocket(app, browser, other_site):
    before = len(app.sessions)
    page = browser.new_page()
    try:
        page.goto(other_site)
        result = wait_until(lambda: page.evaluate("window.result"), timeout_s=60, what="the websocket's fate")
        assert result in ("error", "closed")
        assert len(app.sessions) == before
    finally:
        page.close()
    # the app's own page still opens, under each loopback name
    for host in ("127.0.0.1", "localhost"):
        own = browser.new_page()
        try:
            own.goto(f"http://{host}:{app.server.get_port()}/")
            own.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
        finally:
            own.close()


def test_the_token_link_opens_the_inspector_in_chromium_and_a_bare_address_does_not(demo_root, tmp_path, browser):
    from inspector.app import page_url, serve
    server, gated = serve(InspectorArgs(dataroot=demo_root, port=free_port(), require_token=True,
                                        cache_dir=tmp_path))
    try:
        page = browser.new_page()
        try:
            page.goto(page_url(gated))
            page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
            wait_until(lambda: gated.sessions, what="the session")
            page.goto(f"http://127.0.0.1:{server.get_port()}/")  # the cookie opens the page without the query
            page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
        finally:
            page.close()
        stranger = browser.new_context().new_page()  # no cookie
        try:
            stranger.goto(f"http://127.0.0.1:{server.get_port()}/")
            assert "access token" in stranger.content()
        finally:
            stranger.context.close()
    finally:
        server.stop()


# --- a busy port is refused, not silently replaced --------------------------------------------------
def test_a_busy_port_given_is_refused_and_a_busy_default_is_said(demo_root, tmp_path, monkeypatch):
    import socket

    import inspector.app as app_module
    from inspector.app import PortInUse, serve
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(PortInUse, match=f"port {port} on 127.0.0.1 is in use"):
            serve(InspectorArgs(dataroot=demo_root, port=port, cache_dir=tmp_path))
        monkeypatch.setattr(app_module, "DEFAULT_PORT", port)
        server, app = serve(InspectorArgs(dataroot=demo_root, cache_dir=tmp_path))
        try:
            assert server.get_port() != port
            assert app.port_note == f"port {port} is in use, so this inspector serves on port {server.get_port()}"
        finally:
            server.stop()
