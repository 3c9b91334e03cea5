"""Text from files (backbone, model and scene names, error lines) made safe to print on a terminal.

A results file is untrusted: a name holding ESC sequences would retitle the terminal, clear it or
rewrite what was printed before it. Every control character (C0, DEL, C1 such as the 8-bit CSI), the
invisible format characters (bidirectional overrides, zero-width marks) and line or paragraph separators
are shown as their escape instead (`\\x1b`, `\\u202e`); newlines are kept where the printed text is
several lines, tabs always.
"""
from __future__ import annotations

import unicodedata

KEPT = "\t"


def _escape(ch: str) -> str:
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def terminal_text(text: object, keep_newlines: bool = True) -> str:
    """`str(text)` with every character a terminal could act on escaped (idempotent: escapes are plain ASCII)."""
    kept = KEPT + ("\n" if keep_newlines else "")
    return "".join(ch if ch in kept or unicodedata.category(ch) not in ("Cc", "Cf", "Zl", "Zp") else _escape(ch)
                   for ch in str(text))
