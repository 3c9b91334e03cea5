"""The command lines' logging: one logger tree per package, --verbose for debug lines, untrusted text escaped."""
from __future__ import annotations

import logging

import pytest

from openemma.logs import PACKAGES, configure_logging


@pytest.fixture
def restore_loggers():
    saved = {n: (logging.getLogger(n).handlers[:], logging.getLogger(n).level, logging.getLogger(n).propagate)
             for n in PACKAGES}
    yield
    for name, (handlers, level, propagate) in saved.items():
        logger = logging.getLogger(name)
        logger.handlers[:], logger.level, logger.propagate = handlers, level, propagate


def test_a_logged_model_answer_cannot_drive_the_terminal(restore_loggers, capsys):
    configure_logging("openemma-eval")
    logging.getLogger("openemma.planner.pipeline").error("answer %s", "\x1b]0;pwned\x07\x1b[2J done")
    err = capsys.readouterr().err
    assert err == "openemma-eval: answer \\x1b]0;pwned\\x07\\x1b[2J done\n"


def test_verbose_adds_debug_lines_with_their_logger_and_tracebacks_are_kept(restore_loggers, capsys):
    configure_logging("openemma-inspector")
    logging.getLogger("inspector.session").debug("hidden")
    assert capsys.readouterr().err == ""
    configure_logging("openemma-inspector", verbose=True)
    logging.getLogger("inspector.session").debug("shown")
    try:
        raise ValueError("bad frame")
    except ValueError:
        logging.getLogger("inspector.controllers.planning").exception("a run failed")
    err = capsys.readouterr().err
    assert "openemma-inspector: DEBUG inspector.session: shown" in err
    assert "ERROR inspector.controllers.planning: a run failed" in err and "ValueError: bad frame" in err
