"""Messages to the browser user: sentences in the app's terms, short enough for a toast.

A toast shows a few lines; the whole text of every message stays in the Messages folder
(`panels/messages_panel.py`), where an error a user has to act on can be read and copied.
"""
from __future__ import annotations

from openemma.backbones import ModelNotFound

TOAST_CHARS = 170
EXPECTED_ERRORS = (OSError, ValueError, RuntimeError, TimeoutError, KeyError, LookupError)


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """'1 keyframe', '2 keyframes', '1,204 keyframes': a count with its noun in the right number."""
    return f"{n:,} {noun if n == 1 else plural or noun + 's'}"


def as_sentence(text: str) -> str:
    """`text` ending in a full stop unless it already ends a sentence."""
    text = str(text).strip()
    return text if not text or text[-1] in ".!?…" else text + "."


def describe_failure(exc: BaseException) -> str:
    """What went wrong, as a user reads it: the error's own words for the errors this code raises
    on purpose; for anything else its words plus where the traceback is."""
    if isinstance(exc, OSError) and exc.strerror:
        where = f" ({exc.filename})" if exc.filename else ""
        return as_sentence(f"{exc.strerror}{where}")
    words = str(exc).strip() or "no details were given"
    if isinstance(exc, EXPECTED_ERRORS) and not isinstance(exc, KeyError):
        return as_sentence(words)
    return as_sentence(f"{words} (an unexpected {type(exc).__name__}; the terminal running "
                       "openemma-inspector shows the traceback)")


def describe_load_failure(exc: BaseException) -> str:
    """Why a backbone did not load, in the inspector's terms: for a model missing from this machine, how
    to get it here (not the library's Python call); otherwise as `describe_failure`."""
    if not isinstance(exc, ModelNotFound):
        return describe_failure(exc)
    licence = (f" It is gated: accept its licence at {exc.licence_url} and log in to Hugging Face first."
               if exc.licence_url else "")
    download = f" with `{exc.download}`" if exc.download else ""
    return (f"{exc.model} is not on this machine: it is neither in a model folder this inspector offers nor in "
            f"the local Hugging Face cache.{licence} Download it once in a terminal{download}, then load it "
            "again; or whoever starts openemma-inspector can offer a folder holding it with --model-dir.")


def whole_sentences(body: str, max_chars: int) -> str:
    """The start of `body` of at most about `max_chars`: whole sentences where they fit, else cut at a word
    with an ellipsis; `body` itself when it fits."""
    body = as_sentence(body)
    if len(body) <= max_chars:
        return body
    cut = body[:max_chars]
    end = max(cut.rfind(". "), cut.rfind("? "), cut.rfind("! "))
    return cut[:end + 1] if end > max_chars // 4 else cut[:cut.rfind(" ")] + " …"


def toast_text(body: str) -> str:
    """The start of `body` that fits a toast: whole sentences where they fit, then a pointer to
    the full text."""
    head = whole_sentences(body, TOAST_CHARS)
    return head if head == as_sentence(body) else f"{head} The full message is under Messages, below Run."
