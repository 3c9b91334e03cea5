"""GPT-4o, or any OpenAI-compatible chat server (vLLM, SGLang, Ollama) by base URL.

The API key is read from the environment variable named by `api_key_env` each time a batch is
sent and lives only in that batch's client: it is never kept on the backbone, logged, shown in
errors or written to results. Images go as base64 JPEG data URLs. Requests run concurrently, at
most `max_concurrency` in flight per backbone across all threads and batches (so an evaluation
with N workers never has more than N requests at the server); 429 and 5xx answers and timeouts are retried
with exponential backoff (honouring Retry-After), other failures raise a BackboneError at once. An
error names the server and quotes what it answered (HTTP status, and the message of a JSON error
body -- FastAPI's `detail`, OpenAI's `error.message` -- or the start of any other body), since a
proxy's HTML page or a server's own error text says more than the client library's exception
("Error code: 400").

An answer is read as it arrives, uncompressed (the request asks for identity encoding), and at most
`max_answer_bytes` of it (4 MiB; a chat completion is kilobytes) within `timeout_s` of sending the request:
a server streaming an endless or huge body, or trickling it byte by byte, fails that request with an error
naming the server instead of filling the memory of the evaluation or of the inspector that shares it.

A request with an `answer_format` (`--constrain answer`) asks for OpenAI structured outputs: `response_format`
with its strict JSON schema (free reasoning, then exactly n_future bounded pairs; vLLM and SGLang honour it too).
The JSON answer is read back as the text the parser reads (`AnswerFormat.text_from_json`: the reasoning, then a
`Final answer:` line), so its record looks like any other; a server that refuses the schema (HTTP 400 or 422)
gets an error naming the option.
"""
from __future__ import annotations

import base64
import importlib
import io
import json
import os
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, Future, wait
from typing import Sequence

import openai

from openemma.backbones.base import (
    AnswerFormat,
    Backbone,
    BackboneError,
    Cancelled,
    Generation,
    GenerationRequest,
    check_cancel,
    to_pil,
)

OPENAI_URL = "https://api.openai.com/v1"
NO_KEY = "EMPTY"  # what local servers started without --api-key accept
MAX_ANSWER_BYTES = 4 * 2 ** 20  # per response; a chat completion of 1024 tokens is about 10 kB
_DEADLINE = "openemma_deadline"  # request extension: time.monotonic() by which the whole answer must be in


def _http_library():
    """The HTTP library the installed openai client is built on (httpx2 since openai 3, httpx before)."""
    client = next(c for c in openai.DefaultHttpxClient.__mro__ if c.__name__ == "Client")
    return importlib.import_module(client.__module__.partition(".")[0])


_HTTP = _http_library()


class AnswerRefused(Exception):
    """A response read no further (too large, too slow, compressed): its message names the server."""


class _BoundedBody(_HTTP.SyncByteStream):
    """A response body passed on chunk by chunk as it arrives, ending in AnswerRefused past `max_bytes` in all
    or past `deadline` (time.monotonic()), so that neither a fast endless stream nor a slow trickle is kept."""

    def __init__(self, stream, url: str, max_bytes: int, deadline: float, timeout_s: float):
        self._stream, self._url, self._max_bytes = stream, url, max_bytes
        self._deadline, self._timeout_s = deadline, timeout_s

    def __iter__(self):
        n_bytes = 0
        for chunk in self._stream:
            n_bytes += len(chunk)
            if n_bytes > self._max_bytes:
                raise AnswerRefused(f"{self._url} sent an answer longer than {_mib(self._max_bytes)}: "
                                    f"stopped reading it")
            if time.monotonic() > self._deadline:
                raise AnswerRefused(f"{self._url} did not finish its answer within {self._timeout_s:g} s")
            yield chunk

    def close(self) -> None:
        self._stream.close()


def _settle(future: Future, work, *args) -> None:
    """Run `work(*args)` into `future` (its result or its exception)."""
    try:
        future.set_result(work(*args))
    except BaseException as exc:  # noqa: BLE001 - handed to the caller, who raises it
        future.set_exception(exc)


def _mib(n_bytes: int) -> str:
    return f"{n_bytes / 2 ** 20:g} MiB"


def _excerpt(body: str, n: int = 200) -> str:
    """The start of a response body for an error message: quoted, on one line."""
    return repr(body[:n]) + ("..." if len(body) > n else "")


def server_message(body: str, n: int = 500) -> str:
    """What an HTTP error body says, quoted: the message of a JSON error (`{"detail": ...}` from FastAPI
    servers such as `transformers serve`, `{"error": {"message": ...}}` from OpenAI, vLLM and SGLang,
    `{"message": ...}`), else the start of the body."""
    try:
        data = json.loads(body)
    except ValueError:
        data = None
    if isinstance(data, dict):
        error = data.get("error")
        for text in (data.get("detail"), error.get("message") if isinstance(error, dict) else error,
                     data.get("message")):
            if isinstance(text, list):  # FastAPI's validation errors: [{"loc": ..., "msg": ...}, ...]
                text = "; ".join(str(e.get("msg", e)) if isinstance(e, dict) else str(e) for e in text)
            if isinstance(text, str) and text.strip():
                return _excerpt(text.strip(), n)
    return _excerpt(body)


def image_data_url(image, quality: int = 90) -> str:
    buf = io.BytesIO()
    to_pil(image).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class OpenAICompatibleBackbone(Backbone):
    max_images = 16  # GPT-4o and vLLM's Qwen2-VL take several images per message
    def __init__(self, model: str = "gpt-4o", base_url: str | None = None, api_key_env: str | None = "OPENAI_API_KEY",
                 name: str | None = None, timeout_s: float = 120.0, max_retries: int = 4, backoff_s: float = 1.0,
                 max_backoff_s: float = 30.0, max_concurrency: int = 8, max_new_tokens: int = 1024,
                 jpeg_quality: int = 90, max_answer_bytes: int = MAX_ANSWER_BYTES):
        self.model = model
        self.name = name or model
        self.base_url = base_url
        self.url = (base_url or OPENAI_URL).rstrip("/")
        self.api_key_env = api_key_env
        self.timeout_s = float(timeout_s)
        self.max_retries = int(max_retries)
        self.backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self.max_concurrency = max(1, int(max_concurrency))
        self._slots = threading.BoundedSemaphore(self.max_concurrency)  # requests in flight, all threads
        self.max_new_tokens = int(max_new_tokens)
        self.jpeg_quality = int(jpeg_quality)
        self.max_answer_bytes = int(max_answer_bytes)
        self._api_key()  # fail at load, not at the first frame

    def _api_key(self) -> str:
        """The key of `api_key_env`; None sends none (a local server must never get another's key)."""
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            return key
        if self.base_url is None:
            raise BackboneError(f"no API key: set the environment variable {self.api_key_env} "
                                f"(or name another one with api_key_env=...)")
        return NO_KEY

    def _http_client(self):
        """The openai client's HTTP client, reading every response (redirects and errors too) through
        `_BoundedBody`: the hooks run for each request and response, before any of a body is read."""
        def on_request(request) -> None:
            request.headers["accept-encoding"] = "identity"  # the cap counts the bytes a body really is
            request.extensions.setdefault(_DEADLINE, time.monotonic() + self.timeout_s)  # kept over redirects

        def on_response(response) -> None:
            encoding = response.headers.get("content-encoding", "identity").strip().lower()
            if encoding not in ("", "identity"):
                raise AnswerRefused(f"{self.url} sent a compressed answer (Content-Encoding {encoding!r}) "
                                    f"though asked for a plain one")
            length = response.headers.get("content-length", "").strip()
            if length.isascii() and length.isdigit() and (len(length) > 15 or int(length) > self.max_answer_bytes):
                raise AnswerRefused(f"{self.url} announced an answer of {length[:20]} bytes, over the "
                                    f"{_mib(self.max_answer_bytes)} limit")
            response.stream = _BoundedBody(response.stream, self.url, self.max_answer_bytes,
                                           response.request.extensions[_DEADLINE], self.timeout_s)
        return openai.DefaultHttpxClient(event_hooks={"request": [on_request], "response": [on_response]})

    def _messages(self, request: GenerationRequest, urls: dict[int, str]) -> list[dict]:
        """Chat messages: the system text, then the images, then the question, so that the requests of one keyframe
        share their longest prefix in a server's prefix cache (vLLM, SGLang) and the image is encoded once.
        `urls` caches each image's data URL by id, as a batch often shares one image."""
        content = []
        for im in request.images:
            if id(im) not in urls:
                urls[id(im)] = image_data_url(im, self.jpeg_quality)
            content.append({"type": "image_url", "image_url": {"url": urls[id(im)]}})
        content.append({"type": "text", "text": request.user})
        messages = [{"role": "system", "content": request.system}] if request.system else []
        return messages + [{"role": "user", "content": content}]

    def _delay(self, attempt: int, exc: Exception) -> float:
        delay = self.backoff_s * 2 ** attempt
        response = getattr(exc, "response", None)
        try:
            delay = max(delay, float(response.headers.get("retry-after")))
        except (AttributeError, TypeError, ValueError):
            pass
        return min(delay, self.max_backoff_s)

    def _fail(self, exc: Exception, key: str, constrained: bool = False) -> BackboneError:
        status = getattr(exc, "status_code", None)
        detail = str(getattr(exc, "message", exc))[:300]
        if isinstance(exc, openai.APIStatusError):  # str(exc) is often just "Error code: 400"
            detail = server_message(exc.response.text)
        if isinstance(exc, (openai.AuthenticationError, openai.PermissionDeniedError)):
            text = (f"the server at {self.url} refused the API key from ${self.api_key_env} (HTTP {status}): "
                    f"check that variable")
        elif isinstance(exc, openai.NotFoundError):
            text = f"model {self.model!r} not found at {self.url} (HTTP 404): check the model name the server serves"
        elif isinstance(exc, openai.APITimeoutError):
            text = f"{self.url} did not answer within {self.timeout_s:g} s ({self.max_retries + 1} tries)"
        elif isinstance(exc, openai.APIConnectionError) and isinstance(exc.__cause__, AnswerRefused):
            text = str(exc.__cause__)  # openai before 3 wraps what the HTTP client's hooks raise
        elif isinstance(exc, openai.APIConnectionError):
            cause = exc.__cause__ or exc
            text = (f"could not connect to {self.url}: {type(cause).__name__}: {str(cause)[:200]}. "
                    f"Is the server (vLLM, SGLang, Ollama) running at that base_url?")
        elif isinstance(exc, (openai.RateLimitError, openai.InternalServerError)):
            text = f"the server at {self.url} answered HTTP {status} ({self.max_retries + 1} tries at most): {detail}"
        elif constrained and isinstance(exc, (openai.BadRequestError, openai.UnprocessableEntityError)):
            text = (f"the server at {self.url} refused a request with --constrain answer (structured outputs: "
                    f"response_format json_schema, strict) with HTTP {status}: {detail}. If it does not support "
                    f"structured outputs, plan with --constrain off (the inspector's Constrain: off)")
        elif isinstance(exc, openai.APIStatusError):  # refused outright: not retried
            text = f"the server at {self.url} answered HTTP {status}: {detail}"
        else:
            text = f"request to {self.url} failed: {type(exc).__name__}: {detail}"
        return self._error(text, key)

    def _error(self, text: str, key: str) -> BackboneError:
        """The error to raise, never showing the key (a server may echo it back)."""
        if key and key != NO_KEY:
            text = text.replace(key, "***")
        return BackboneError(f"{self.name}: {text}")

    def _answer(self, raw, key: str, seconds: float, fmt: AnswerFormat | None = None) -> Generation:
        """The Generation in a raw response, or an error quoting the body when it is not a chat completion
        (the client library would raise JSONDecodeError or hand back the body as a str). With `fmt`, a JSON
        answer of its schema becomes the parser's text; JSON that is not (an answer cut at max_tokens) stays as
        sent, for the parser to find no complete answer in."""
        http = raw.http_response
        try:
            resp = raw.parse()
            if resp.choices == []:
                raise self._error(f"{self.url} returned no choices", key)
            choice, usage = resp.choices[0], resp.usage
            text = choice.message.content or ""
            if not isinstance(text, str):
                raise TypeError(text)
            if fmt is not None:
                text = fmt.text_from_json(text) or text
            return Generation(text, seconds, usage.prompt_tokens if usage else None,
                              usage.completion_tokens if usage else None, choice.finish_reason)
        except (ValueError, TypeError, AttributeError, IndexError, KeyError):
            raise self._error(f"{self.url} answered HTTP {http.status_code} with a body that is not an OpenAI chat "
                              f"completion: {_excerpt(http.text)}", key) from None

    def _one(self, client: openai.OpenAI, key: str, messages: list[dict], request: GenerationRequest,
             cancel: threading.Event | None) -> Generation:
        t0 = time.perf_counter()
        # Our retries, not the openai client's (built with max_retries=0, so they do not multiply): the client
        # sleeps out its backoff and a Retry-After of up to 2 minutes in time.sleep, which neither the inspector's
        # Cancel nor --sample-deadline can interrupt; here the wait is cancel.wait, honouring Retry-After up to
        # max_backoff_s, and a waiting request gives its concurrency slot back to the others.
        for attempt in range(self.max_retries + 1):
            while not self._slots.acquire(timeout=0.1):
                check_cancel(cancel)
            try:
                check_cancel(cancel)
                constraint = {"response_format": request.answer_format.response_format()} \
                    if request.answer_format is not None else {}
                raw = client.chat.completions.with_raw_response.create(
                    model=self.model, messages=messages, temperature=float(request.temperature),
                    max_tokens=int(request.max_new_tokens or self.max_new_tokens), **constraint)
                break
            except (openai.RateLimitError, openai.InternalServerError, openai.APITimeoutError) as exc:
                if attempt == self.max_retries:
                    raise self._fail(exc, key, request.answer_format is not None) from None
                if (cancel or threading.Event()).wait(self._delay(attempt, exc)):
                    raise Cancelled("cancelled") from None
            except openai.OpenAIError as exc:
                raise self._fail(exc, key, request.answer_format is not None) from None
            except AnswerRefused as exc:  # not retried: the server would send it again
                raise self._error(str(exc), key) from None
            finally:
                self._slots.release()
        return self._answer(raw, key, time.perf_counter() - t0, request.answer_format)

    def generate(self, requests: Sequence[GenerationRequest],
                 cancel: threading.Event | None = None) -> list[Generation]:
        if not requests:
            return []
        key = self._api_key()
        urls: dict[int, str] = {}
        messages = [self._messages(r, urls) for r in requests]
        # the client's own per-request timeout; its retries off, since _one retries
        with openai.OpenAI(api_key=key, base_url=self.url, timeout=self.timeout_s, max_retries=0,
                           http_client=self._http_client()) as client:
            # One daemon thread a request (self._slots caps those in flight): a request left waiting on a server
            # when the call ends (a cancel, another request's error) must not keep the process from exiting,
            # as a ThreadPoolExecutor's workers would, joined at exit until the request's timeout. `ended` stops
            # the requests not sent yet, and a backoff.
            ended = threading.Event()
            futures = [Future() for _ in requests]
            for future, m, r in zip(futures, messages, requests):
                threading.Thread(target=_settle, args=(future, self._one, client, key, m, r, ended), daemon=True,
                                 name=f"request {self.url}").start()
            try:
                while True:  # poll, so that a cancel ends the call while requests are still in flight
                    done, pending = wait(futures, timeout=0.1, return_when=FIRST_EXCEPTION)
                    for f in done:
                        if f.exception() is not None:
                            raise f.exception()
                    if not pending:
                        return [f.result() for f in futures]
                    check_cancel(cancel)
            finally:
                ended.set()

    def __repr__(self) -> str:
        return f"<OpenAICompatibleBackbone {self.name!r} model={self.model!r} at {self.url}, key from ${self.api_key_env}>"
