"""Messages to the browser user: sentences in the app's terms, short enough for a toast.

A toast shows a few lines; the whole text of every message stays in the Messages folder
(`panels/messages_panel.py`), where an error a user has to act on can be read and copied.
"""
from __future__ import annotations

TOAST_CHARS = 170
EXPECTED_ERRORS = (OSError, ValueError, RuntimeError, TimeoutError, KeyError, LookupError)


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


def toast_text(body: str) -> str:
    """The start of `body` that fits a toast: whole sentences where they fit, then a pointer to
    the full text."""
    body = as_sentence(body)
    if len(body) <= TOAST_CHARS:
        return body
    cut = body[:TOAST_CHARS]
    end = max(cut.rfind(". "), cut.rfind("? "), cut.rfind("! "))
    head = cut[:end + 1] if end > 40 else cut[:cut.rfind(" ")] + " …"
    return f"{head} The full message is under Messages, below Run."
