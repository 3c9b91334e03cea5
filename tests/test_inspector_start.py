"""Wrong command-line arguments: one line naming the option, exit 1, and no server started."""
import subprocess
import sys

import pytest

import inspector.app as app_module
from inspector.app import InspectorArgs, serve


@pytest.fixture
def no_server(monkeypatch):
    """serve() fails the test if it gets as far as starting viser's server."""
    def refuse(*args, **kwargs):
        raise AssertionError("the server started before the arguments were checked")
    monkeypatch.setattr(app_module, "guarded_viser_server", refuse)


@pytest.mark.parametrize("option, value, error, words", [
    ("results", "nope.jsonl", FileNotFoundError, "--results"),
    ("layout", "nope", ValueError, "--layout 'nope'"),
    ("detector_weights", "nope.pt", FileNotFoundError, "--detector-weights"),
    ("api_server", ("vllm",), ValueError, "--api-server 'vllm'"),
    ("model_dir", ("nope",), NotADirectoryError, "--model-dir"),
    ("results_dir", ("nope",), NotADirectoryError, "--results-dir"),
])
def test_each_wrong_argument_is_refused_before_the_server_starts(tmp_path, no_server, option, value, error, words):
    if isinstance(value, str) and option != "layout":
        value = tmp_path / value
    elif option in ("model_dir", "results_dir"):
        value = (tmp_path / value[0],)
    with pytest.raises(error) as info:
        serve(InspectorArgs(cache_dir=tmp_path, **{option: value}))
    assert str(info.value).startswith(words)


def test_a_results_file_with_no_run_record_is_refused_before_the_server_starts(tmp_path, no_server):
    bad = tmp_path / "results.jsonl"
    bad.write_text('{"not": "a record"}\nnot json\n')
    with pytest.raises(ValueError, match=r"--results .*results.jsonl: none of its 2 lines is a run record"):
        serve(InspectorArgs(cache_dir=tmp_path, results=tmp_path))


def test_the_command_prints_one_line_and_exits_1_without_a_banner(tmp_path):
    done = subprocess.run([sys.executable, "-m", "inspector.app", "--cache-dir", str(tmp_path),
                           "--results", str(tmp_path / "nope.jsonl")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"openemma-inspector: --results {tmp_path / 'nope.jsonl'}: no such file or folder with a results.jsonl"]
    assert "viser" not in done.stdout + done.stderr and "Server stopped" not in done.stdout + done.stderr
