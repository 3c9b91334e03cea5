"""Logging for the command lines: each module logs to `logging.getLogger(__name__)` (so one logger tree per
package, `openemma` and `inspector`), and a command line configures the output once, with `--verbose`
for debug lines. What is logged may hold untrusted text (a model's answer in an exception, a file name
from a dataroot), so every line is printed through `terminal_text`."""
from __future__ import annotations

import logging
import sys

from openemma.evaluation.terminal import terminal_text

PACKAGES = ("openemma", "inspector")


class TerminalFormatter(logging.Formatter):
    """`program: message`, tracebacks included, with every character a terminal could act on escaped."""

    def format(self, record: logging.LogRecord) -> str:
        return terminal_text(super().format(record))


def configure_logging(program: str, verbose: bool = False) -> None:
    """Print the project's warnings and errors (with `verbose`, its info and debug lines too) on stderr."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(TerminalFormatter(f"{program}: %(levelname)s %(name)s: %(message)s" if verbose
                                           else f"{program}: %(message)s"))
    for name in PACKAGES:
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(logging.DEBUG if verbose else logging.INFO)
        logger.propagate = False
