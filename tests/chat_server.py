"""A real HTTP server on 127.0.0.1 speaking the OpenAI chat-completions protocol, for tests.

It records every request (lower-cased headers and JSON body), can play scripted failures first (status,
body, headers; a str body goes out as it is, see `raw`), answers the rest with `reply(body) -> text` after
`delay_s` (a hanging server: a long delay, ended by `close`), and counts concurrent requests. With
`stream` set, unscripted requests get `stream(body) -> (headers, chunks)` instead (None: the usual answer):
HTTP 200 and the chunks as they come, the body ended by closing the connection (an endless, huge or
trickled answer).
"""
from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest


class ChatServer:
    def __init__(self):
        self.requests: list[dict] = []
        self.script: list[tuple[int, dict, dict]] = []  # played first, one per request
        self.reply = lambda body: "Final answer: " + ", ".join("[5.0, 0.01]" for _ in range(10))
        self.delay_s = 0.0
        self.stream = None  # body -> (headers, iterable of bytes), see the module's docstring
        self.closed = threading.Event()
        self.in_flight = self.max_in_flight = 0
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep pytest output clean
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers.get("content-length", 0))) or b"{}")
                with server._lock:
                    server.requests.append({"path": self.path, "body": body,
                                            "headers": {k.lower(): v for k, v in self.headers.items()}})
                    server.in_flight += 1
                    server.max_in_flight = max(server.max_in_flight, server.in_flight)
                    scripted = server.script.pop(0) if server.script else None
                counted = True
                try:
                    server.closed.wait(server.delay_s)
                    if scripted:
                        status, payload, headers = scripted
                    elif server.stream is not None and (streamed := server.stream(body)) is not None:
                        headers, chunks = streamed
                        with server._lock:
                            server.in_flight -= 1
                            counted = False
                        self.send_response(200)
                        for k, v in {"content-type": "application/json", **headers}.items():
                            self.send_header(k, v)
                        self.end_headers()
                        for chunk in chunks:
                            self.wfile.write(chunk)
                        return
                    else:
                        text = server.reply(body)
                        status, headers = 200, {}
                        payload = {"id": "chatcmpl-test", "object": "chat.completion", "created": int(time.time()),
                                   "model": body.get("model"),
                                   "choices": [{"index": 0, "finish_reason": "stop",
                                                "message": {"role": "assistant", "content": text}}],
                                   "usage": {"prompt_tokens": 11, "completion_tokens": len(text.split()),
                                             "total_tokens": 11 + len(text.split())}}
                    headers = {"content-type": "application/json", **headers}
                    data = (payload if isinstance(payload, str) else json.dumps(payload)).encode()
                    with server._lock:  # done before the answer leaves, so the count never overlaps the next request
                        server.in_flight -= 1
                        counted = False
                    self.send_response(status)
                    self.send_header("content-length", str(len(data)))
                    for k, v in headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (timeout tests)
                    pass
                finally:
                    if counted:
                        with server._lock:
                            server.in_flight -= 1

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.05,), daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def close(self):
        self.closed.set()
        self.httpd.shutdown()
        self.httpd.server_close()


def user_text(body: dict) -> str:
    """The text of a request's last user turn (its images come before it, see OpenAICompatibleBackbone)."""
    return next(c["text"] for c in reversed(body["messages"][-1]["content"]) if c["type"] == "text")


def error(status: int, message: str, headers: dict | None = None) -> tuple[int, dict, dict]:
    return status, {"error": {"message": message, "type": "test", "code": status}}, headers or {}


def raw(status: int, body: str, content_type: str = "text/html") -> tuple[int, str, dict]:
    """A scripted answer whose body is sent as it is (not a chat completion, not an OpenAI error)."""
    return status, body, {"content-type": content_type}


@pytest.fixture
def chat_server():
    server = ChatServer()
    yield server
    server.close()


@pytest.fixture(scope="module")
def chat():
    """One server for a whole test module (the browser tests start their app with it)."""
    server = ChatServer()
    yield server
    server.close()
