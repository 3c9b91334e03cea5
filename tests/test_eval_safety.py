"""Issue #23: a model server's answer is bounded; one run per output folder; names from files print escaped;
a full disk is one line naming the folder, and the resume completes."""
from __future__ import annotations

import errno
import itertools
import json
import os
import shutil
import subprocess
import sys
import threading
import tracemalloc

import pytest

from openemma.backbones import BackboneError, load_backbone
from openemma.backbones.base import GenerationRequest
from openemma.cli.eval import EvalArgs, main, run
from openemma.evaluation.records import dumps
from openemma.evaluation.results_file import ERRORS, RESULTS, ResultsFile
from openemma.evaluation.terminal import terminal_text

from .browser import wait_until
from .test_evaluate import write_evaluation_dataroot

ESCAPES = "evil\x1b]0;pwned\x07\x1b[2J\x9b31m\u202e\r"  # retitle, clear, 8-bit CSI, bidi override, carriage return
CAP = 4 * 2 ** 20


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_evaluation_dataroot(tmp_path_factory.mktemp("evalroot"))


def _generate(server, **options):
    backbone = load_backbone("openai-compatible", model="m", base_url=server.url, **options)
    return backbone.generate([GenerationRequest(user="hi")])


def _api_args(root, out, server, **kw):
    return EvalArgs(out=out, dataroot=root, progress=False, backbone="openai-compatible", model="test-model",
                    base_url=server.url, min_past=0, min_future=0, collision="none", **kw)


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


# 3. A model server's answer is read as a stream, at most a few MB, within the request timeout


def test_a_huge_answer_is_cut_at_the_cap_with_an_error_naming_the_server_and_little_memory(chat_server):
    chat_server.stream = lambda body: ({}, itertools.repeat(b" " * 2 ** 20, 256))  # 256 MiB of JSON whitespace
    tracemalloc.start()
    try:
        with pytest.raises(BackboneError, match=f"{chat_server.url} sent an answer longer than 4 MiB"):
            _generate(chat_server)
        peak_bytes = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak_bytes < 8 * CAP  # the body read whole would be 256 MiB, twice over once joined


def test_an_endless_trickle_ends_at_the_request_timeout(chat_server):
    chat_server.stream = lambda body: ({}, (b" " for _ in iter(lambda: chat_server.closed.wait(0.02), True)))
    failed = []
    worker = threading.Thread(target=lambda: failed.append(pytest.raises(BackboneError, _generate, chat_server,
                                                                         timeout_s=0.5, max_retries=0)))
    worker.start()
    worker.join(120)  # without a deadline every read gets a byte within its timeout: it would never end
    assert not worker.is_alive()
    assert f"{chat_server.url} did not finish its answer within 0.5 s" in str(failed[0].value)


def test_an_answer_announced_over_the_cap_is_refused_before_its_body(chat_server):
    def silence():
        yield b"{"
        chat_server.closed.wait(600)
    # a gigabyte announced, a byte sent, then silence: only the header can end it before the timeout
    chat_server.stream = lambda body: ({"content-length": str(10 ** 9)}, silence())
    with pytest.raises(BackboneError, match=r"announced an answer of 1000000000 bytes, over the 4 MiB limit"):
        _generate(chat_server, timeout_s=60)


def test_requests_ask_for_a_plain_answer_and_a_compressed_one_is_refused(chat_server):
    assert _generate(chat_server)[0].text.startswith("Final answer:")
    assert chat_server.requests[-1]["headers"]["accept-encoding"] == "identity"
    chat_server.stream = lambda body: ({"content-encoding": "gzip"}, [b"\x1f\x8b"])  # a gzip bomb would inflate
    with pytest.raises(BackboneError, match="sent a compressed answer \\(Content-Encoding 'gzip'\\)"):
        _generate(chat_server)


def test_an_oversized_answer_is_that_samples_error_and_the_evaluation_goes_on(root, tmp_path, chat_server):
    calls = itertools.count()
    chat_server.stream = lambda body: ({}, itertools.repeat(b" " * 2 ** 20)) if next(calls) == 0 else None
    out = tmp_path / "huge"
    assert run(_api_args(root, out, chat_server, limit=3)) == 1
    (error,) = _lines(out / ERRORS)
    assert "sent an answer longer than 4 MiB" in error["error"] and chat_server.url in error["error"]
    assert len(_lines(out / RESULTS)) == 2


# 7. One run at a time writes an output folder


def test_a_second_run_on_the_same_out_is_refused_naming_the_first_and_nothing_is_done_twice(root, tmp_path,
                                                                                            chat_server):
    out = tmp_path / "twice"
    answer, release = chat_server.reply, threading.Event()

    def held_after_the_first_sample(body) -> str:  # the first run stays mid-run until the second was refused
        if len(chat_server.requests) > 4:
            release.wait(120)
        return answer(body)
    chat_server.reply = held_after_the_first_sample
    cmd = [sys.executable, "-m", "openemma.cli.eval", "--out", str(out), "--dataroot", str(root), "--no-progress",
           "--backbone", "openai-compatible", "--model", "test-model", "--base-url", chat_server.url,
           "--min-past", "0", "--min-future", "0", "--collision", "none", "--limit", "8"]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        wait_until(lambda: (out / RESULTS).exists() and (out / RESULTS).read_text(), timeout_s=120,
                   what="the first run's first line")
        with pytest.raises(SystemExit) as refused:
            main(cmd[3:])
    finally:
        release.set()
        assert first.wait(300) == 0, first.stderr.read().decode()
    message = str(refused.value.code)
    assert message.startswith(f"openemma-eval: {out} is being written by another run (pid {first.pid}: ")
    assert f"eval.py --out {out} " in message and message.endswith("pass --wait to start once it has")
    assert len(_lines(out / RESULTS)) == 8
    assert len(chat_server.requests) == 4 * 8  # three stage-1 questions and stage 2 per sample, once


def test_with_wait_the_second_run_starts_when_the_first_ends(root, tmp_path, capsys):
    out = tmp_path / "wait"
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from openemma.evaluation.runner import folder_lock\n"
                               f"with folder_lock({str(out)!r}):\n    print('held', flush=True); sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    assert holder.stdout.readline() == b"held\n"
    done = []
    waiting = threading.Thread(target=lambda: done.append(run(EvalArgs(out=out, dataroot=root, progress=False,
                                                                       wait=True, collision="none"))))
    waiting.start()
    wait_until(lambda: f"waiting for another run (pid {holder.pid}" in capsys.readouterr().out, timeout_s=60,
               what="the waiting line")
    assert not (out / RESULTS).exists() and waiting.is_alive()
    holder.stdin.close()
    holder.wait(60)
    waiting.join(300)
    assert done == [0] and len(_lines(out / RESULTS)) == 6  # 26 keyframes, 10 past and 10 future needed


# 13. Names from files print with their control characters escaped


def test_terminal_text_escapes_every_control_and_format_character_and_keeps_lines():
    shown = terminal_text(ESCAPES + "\tok\nnext")
    assert shown == "evil\\x1b]0;pwned\\x07\\x1b[2J\\x9b31m\\u202e\\x0d\tok\nnext"
    assert terminal_text(shown) == shown
    assert terminal_text("a\nb", keep_newlines=False) == "a\\x0ab"


def test_compare_and_a_resumed_run_print_names_from_files_escaped(root, tmp_path, capsys):
    out = tmp_path / "evil"
    assert run(EvalArgs(out=out, dataroot=root, progress=False, collision="none", limit=3)) == 0
    lines = _lines(out / RESULTS)
    (out / RESULTS).write_text("".join(json.dumps({**line, "backbone": ESCAPES, "scene_name": ESCAPES}) + "\n"
                                       for line in lines))
    capsys.readouterr()
    assert run(EvalArgs(out=out, dataroot=root, progress=False, collision="none", limit=3)) == 0  # resumed
    with pytest.raises(SystemExit):
        main(["compare", str(out), str(out)])
    with pytest.raises(SystemExit) as no_match:
        main(["compare", str(out), "--select", "none such"])
    printed = capsys.readouterr()
    for text in (printed.out, printed.err, str(no_match.value.code), (out / "summary.md").read_text()):
        assert not any(ch in text for ch in "\x1b\x07\x9b\u202e\r"), text
    assert printed.out.count("evil\\x1b]0;pwned\\x07\\x1b[2J") >= 3  # the summary's rows and compare's
    assert "evil\\x1b]0;pwned" in str(no_match.value.code)


# 15. A full disk: one line naming the folder; the resume completes


def test_a_full_disk_is_one_line_naming_the_folder_and_the_resume_ends_with_every_sample(root, tmp_path,
                                                                                          monkeypatch, capsys):
    out = tmp_path / "full"
    argv = ["--out", str(out), "--dataroot", str(root), "--no-progress", "--min-past", "0", "--min-future", "0",
            "--collision", "none", "--batch-size", "1"]
    write, calls = ResultsFile.write, itertools.count()

    def disk_fills_on_the_fifth_line(self, record):
        if next(calls) == 4:  # as a full disk does: part of the line reaches the file
            with open(self.path, "a", encoding="utf-8") as fh:
                fh.write(dumps(record)[:100])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        write(self, record)
    monkeypatch.setattr(ResultsFile, "write", disk_fills_on_the_fifth_line)
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    message = str(stopped.value.code)
    assert message == (f"openemma-eval: cannot write to {out}: No space left on device; every line written before "
                       f"is kept, and the same command resumes there once it can write")
    assert "Traceback" not in capsys.readouterr().err
    assert (out / RESULTS).read_text().count("\n") == 4  # no line after the torn one
    monkeypatch.setattr(ResultsFile, "write", write)
    with pytest.raises(SystemExit) as resumed:
        main(argv)
    assert resumed.value.code == 0
    tokens = [line["sample_token"] for line in _lines(out / RESULTS)]
    assert len(tokens) == len(set(tokens)) == 26


@pytest.mark.skipif(shutil.which("unshare") is None, reason="needs unshare(1) to mount a tmpfs of its own")
def test_a_real_full_tmpfs_stops_in_one_line_and_the_resume_completes(root, tmp_path):
    """The same on a real full disk: a 48 kB tmpfs in a private mount namespace (skipped where not allowed)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    eval_cmd = (f"{sys.executable} -m openemma.cli.eval --out {disk}/run --dataroot {root} --no-progress "
                f"--min-past 0 --min-future 0 --collision none")
    script = (f"mount -t tmpfs -o size=48k tmpfs {disk} || exit 77; {eval_cmd}; echo rc=$?; "
              f"mount -o remount,size=4m {disk} && {eval_cmd} >/dev/null; echo rc=$?; cat {disk}/run/{RESULTS}")
    done = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    if done.returncode == 77 or "unshare:" in done.stderr:
        pytest.skip(f"no private tmpfs here: {done.stderr.strip()[:200]}")
    assert f"openemma-eval: cannot write to {disk}/run: No space left on device" in done.stderr
    assert "Traceback" not in done.stderr
    out_lines = done.stdout.splitlines()
    assert [line for line in out_lines if line.startswith("rc=")] == ["rc=1", "rc=0"]
    tokens = [json.loads(line)["sample_token"] for line in out_lines if line.startswith("{")]
    assert len(tokens) == len(set(tokens)) == 26
