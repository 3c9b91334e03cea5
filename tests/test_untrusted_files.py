"""Results files, LightEMMA runs and prompt files of someone else's making (issue #23, items 6, 12, 14):
links out of a folder, devices, FIFOs, huge or deeply nested lines are refused one line each, without
blocking, and everything readable is kept."""
from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from inspector.offers import NotOffered, Offers
from inspector.viser_compat import upload_transfers
from openemma.evaluation.lightemma import NotALightEMMARun, import_lightemma
from openemma.evaluation.records import dumps
from openemma.evaluation.results_file import (MAX_DEPTH, MAX_LINE_BYTES, RESULTS, FileRefused, ResultsFile,
                                              parse_records, read_records, results_path)
from openemma.prompts import PromptError, PromptSet

from .viser_forge import send_from_client, upload_part, upload_start

DEEP = "[" * 100_000 + "]" * 100_000  # json.loads and yaml.safe_load raise RecursionError on it


def record(token: str = "tok-1", **fields) -> dict:
    return {"sample_token": token, "scene_name": "scene-0001", "backbone": "kinematic", "method": "openemma",
            "prompt_hash": "abc", "settings": {}, "status": "complete", "pairs": [[1.0, 0.0]],
            "trajectory_xy": [[0.5, 0.0]], **fields}


def results_text(*tokens: str) -> str:
    return "".join(json.dumps(record(t)) + "\n" for t in tokens)


def in_thread(fn, *args):
    """fn(*args) in a thread, so that a call that blocks fails the test instead of hanging it."""
    out: dict = {}

    def run():
        try:
            out["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            out["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(60)
    assert not t.is_alive(), f"{fn.__name__} blocked"
    if "error" in out:
        raise out["error"]
    return out["value"]


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "fifo"
    os.mkfifo(path)
    return path


# --- 12. results folders: only regular files inside the folder ------------------------------------
def test_a_results_folder_lists_only_regular_files_inside_it(tmp_path):
    root, outside = tmp_path / "runs", tmp_path / "secret"
    outside.mkdir()
    (outside / "results.jsonl").write_text(results_text("secret"))
    for name in ("good", "link-out", "zero", "fifo", "link-in", "loop"):
        (root / name).mkdir(parents=True)
    (root / "good" / RESULTS).write_text(results_text("a", "b"))
    (root / "link-out" / RESULTS).symlink_to(outside / "results.jsonl")
    (root / "zero" / RESULTS).symlink_to("/dev/zero")
    os.mkfifo(root / "fifo" / RESULTS)
    (root / "link-in" / RESULTS).symlink_to(root / "good" / RESULTS)  # a link inside the folder is fine
    (root / "loop" / RESULTS).symlink_to(root / "loop" / RESULTS)
    (root / "dir-link").symlink_to(outside, target_is_directory=True)  # never walked into

    offers = Offers(results_roots=(root,))
    files = in_thread(offers.results_files)
    assert sorted(files) == ["runs/good", "runs/link-in"]
    assert files["runs/link-in"] == (root / "good" / RESULTS).resolve()
    for label in ("runs/link-out", "runs/zero", "runs/fifo", "runs/loop", "runs/dir-link"):
        with pytest.raises(NotOffered):
            offers.results_file(label)
    records, bad = in_thread(read_records, offers.results_file("runs/good"))
    assert [r.sample_token for r in records] == ["a", "b"] and bad == 0


def folder_linking_out(tmp_path, name: str):
    """A folder whose results.jsonl is a link to a results file outside it: (folder, that file)."""
    outside = tmp_path / "elsewhere.jsonl"
    outside.write_text(results_text("x"))
    folder = tmp_path / name
    folder.mkdir()
    (folder / RESULTS).symlink_to(outside)
    return folder, outside


def test_a_fifo_a_device_or_a_link_out_is_refused_without_blocking(tmp_path, fifo):
    with pytest.raises(FileRefused, match="is not a regular file"):
        in_thread(read_records, fifo)  # would block forever in open() without O_NONBLOCK
    with pytest.raises(FileRefused, match="is not a regular file"):
        in_thread(read_records, "/dev/zero")  # used to raise MemoryError
    folder, _ = folder_linking_out(tmp_path, "folder")
    with pytest.raises(FileRefused, match="leads outside"):
        read_records(folder / RESULTS, inside=folder)
    loop = tmp_path / "loop.jsonl"
    loop.symlink_to(loop)
    with pytest.raises(FileRefused, match="loop of links"):
        read_records(loop)


def test_the_command_lines_results_folder_may_not_link_out_but_a_named_file_may(tmp_path, fifo):
    """`--results FOLDER` (inspector) and `compare FOLDER`: a results.jsonl linking out of FOLDER is refused;
    a file named itself is the user's choice and its link is followed."""
    folder, outside = folder_linking_out(tmp_path, "run")
    with pytest.raises(FileRefused, match="links outside"):
        results_path(folder)
    assert results_path(folder / RESULTS) == outside.resolve()
    (tmp_path / "piped").mkdir()
    (tmp_path / "piped" / RESULTS).symlink_to(fifo)
    with pytest.raises(FileRefused, match="not a regular file"):
        in_thread(results_path, fifo)
    with pytest.raises(FileRefused):
        in_thread(results_path, tmp_path / "piped")


def test_a_results_file_over_its_cap_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / RESULTS
    path.write_text(results_text("a", "b", "c"))
    with pytest.raises(FileRefused, match=r"is \d\d\d bytes; files of at most 100 bytes are read"):
        read_records(path, max_bytes=100)


# --- 6, 14. lines parsed one at a time, each bounded --------------------------------------------
@pytest.mark.parametrize("bad_line", [
    "x" * (MAX_LINE_BYTES + 10),  # longer than a line may be: skipped unparsed
    DEEP,  # RecursionError in json.loads
    json.dumps(record("deep", note=json.loads("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1)))),  # loads, too deep
    "\udcff not utf-8",
    "[1, 2]",
])
def test_a_bad_line_is_counted_and_the_other_lines_are_kept(tmp_path, bad_line):
    data = (results_text("a") + bad_line + "\n" + results_text("b")).encode("utf-8", "surrogateescape")
    (tmp_path / RESULTS).write_bytes(data)
    for records, bad in (read_records(tmp_path / RESULTS), parse_records(data, "up.jsonl")):
        assert [r.sample_token for r in records] == ["a", "b"] and bad == 1


def test_an_upload_of_bad_lines_only_is_one_message_naming_it():
    with pytest.raises(ValueError, match=r"^up\.jsonl is not a results.jsonl file: none of its 2 lines"):
        parse_records((DEEP + "\n\x89PNG\n").encode(), "up.jsonl")


def test_a_record_nesting_to_the_cap_is_kept():
    nested = json.loads("[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1))  # the record itself is level 1
    records, bad = parse_records(dumps(record("ok", note=nested)) + "\n")
    assert [r.sample_token for r in records] == ["ok"] and bad == 0


def test_resuming_an_evaluation_counts_a_deep_line_and_keeps_writing(tmp_path):
    (tmp_path / RESULTS).write_text(results_text("a") + DEEP + "\n")
    results = ResultsFile(tmp_path / RESULTS)
    try:
        assert [r.sample_token for r in results.records] == ["a"] and results.n_bad_lines == 1
    finally:
        results.close()


# --- 6. uploads refused by their size before viser assembles them --------------------------------
@pytest.fixture
def upload_server():
    import viser
    from tests.browser import free_port
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield server
    server.stop()


def test_an_upload_over_the_cap_is_dropped_at_its_start_or_once_its_parts_pass_it(upload_server):
    from inspector.uploads import refuse_uploads_over

    gui = upload_server.gui
    button, other = gui.add_upload_button("Upload"), gui.add_upload_button("Other")
    refused: list[tuple[str, int]] = []
    done = threading.Semaphore(0)

    def note(name, size):
        refused.append((name, size))
        done.release()

    refuse_uploads_over(gui, button, 1000, note)
    transfers = upload_transfers(gui)

    def start(uuid, size, parts, to=button):
        send_from_client(upload_server, upload_start(to, uuid, size, parts))

    def part(uuid, index, content, to=button):
        send_from_client(upload_server, upload_part(to, uuid, index, content))

    start("big", 100_000_000, 200)  # stated too big: dropped before any part is buffered
    assert "big" not in transfers and done.acquire(timeout=30) and refused == [("big.jsonl", 100_000_000)]
    part("big", 0, b"x" * 600)
    assert "big" not in transfers

    start("liar", 10, 3)  # states 10 bytes, sends more: dropped once what arrived passes the cap
    part("liar", 0, b"x" * 600)
    assert "liar" in transfers
    part("liar", 1, b"x" * 600)
    assert "liar" not in transfers and done.acquire(timeout=30) and refused[-1] == ("liar.jsonl", 1200)

    start("small", 900, 2)  # within the cap: assembled as viser does
    part("small", 0, b"a" * 450)
    part("small", 1, b"b" * 450)
    assert button.value.content == b"a" * 450 + b"b" * 450 and len(refused) == 2

    start("other", 100_000_000, 1, to=other)  # another button is not this check's business
    assert "other" in transfers and len(refused) == 2


# --- 12. openemma-eval import lightemma: one line per bad file or frame, the rest imported -------
def frame(index: int, **changes) -> dict:
    f = {"frame_index": index, "sample_token": f"token-{index}", "image_name": f"{index}.jpg",
         "ego_info": {"obs_actions": [[5.0, 0.0]] * 6, "gt_positions": [[2.5 * (i + 1), 0.0] for i in range(6)],
                      "obs_positions": [[-1.0, 0.0], [0.0, 0.0]]},
         "inference": {"scene_prompt": ["describe"], "scene_description": ["a road"], "intent_prompt": ["intent"],
                       "driving_intent": ["straight"], "waypoint_prompt": ["pairs"],
                       "pred_actions_str": str([(5.0, 0.0)] * 6)},
         "token_usage": {"scene_prompt": {"input": 10, "output": 5}}, "time_usage": {"scene_prompt": 1.5}}
    f.update(changes)
    return f


def write_scene(folder: Path, name: str, content) -> Path:
    (folder / "output").mkdir(parents=True, exist_ok=True)
    path = folder / "output" / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


def test_bad_frames_and_scene_files_are_one_line_each_and_the_other_frames_import(tmp_path):
    run, outside = tmp_path / "run", tmp_path / "outside.json"
    write_scene(run, "scene-0001.json", {"scene_info": {"name": "scene-0001"}, "frames": [
        frame(0),
        frame(1, sample_token=None),
        frame(2, ego_info={"obs_actions": [["fast\x1b[31m", 0.0]]}),  # "could not convert string to float"
        frame(3, image_name=json.loads("[" * 40 + "]" * 40)),  # deeper than a results line may be
        "a frame as text",
        frame(5),
    ]})
    write_scene(run, "scene-0002.json", {"frames": "not a list"})
    write_scene(run, "scene-0003.json", {"frames": {"0": frame(9)}})
    write_scene(run, "scene-0004.json", '{"frames": ' + DEEP + "}")
    outside.write_text(json.dumps({"frames": [frame(7)]}))
    (run / "output" / "scene-0005.json").symlink_to(outside)
    (run / "output" / "scene-0006.json").symlink_to("/dev/zero")
    os.mkfifo(run / "output" / "scene-0007.json")
    lines: list[str] = []
    (model, n_frames, n_written), = in_thread(import_lightemma, run, tmp_path / "out", lines.append)
    records, bad = read_records(tmp_path / "out" / RESULTS)
    assert [r.sample_token for r in records] == ["token-0", "token-5"] and bad == 0
    assert (model, n_frames, n_written) == ("run", 2, 2)
    assert len(lines) == 10 and all("\n" not in line and "\x1b" not in line for line in lines), lines
    by_start = {line.split(": ", 1)[0]: line for line in lines}
    scene1 = str(run / "output" / "scene-0001.json")
    assert "sample_token" in by_start[f"{scene1}, frame 1"]
    assert "ego_info.obs_actions is the text 'fast\\x1b[31m', not a number" in by_start[f"{scene1}, frame 2 (token-2)"]
    assert "deeper than" in by_start[f"{scene1}, frame 3 (token-3)"]
    assert "is the text 'a frame as text', not an object" in by_start[f"{scene1}, frame 4"]
    for scene, why in (("0002", "no list of frames"), ("0003", "no list of frames"), ("0004", "nests too deep"),
                       ("0005", "leads outside"), ("0006", "leads outside"), ("0007", "not a regular file")):
        line = next(line for line in lines if f"scene-{scene}.json" in line)
        assert "is not a LightEMMA scene file" in line and why in line, line


def test_a_run_where_nothing_imports_is_one_error_and_the_command_prints_no_traceback(tmp_path, capsys):
    from openemma.cli.eval import main
    write_scene(tmp_path / "run", "scene-0001.json", {"frames": [frame(0, sample_token=None), 3]})
    with pytest.raises(NotALightEMMARun, match=r"nothing was imported: .*frame 0: .*sample_token.*\(and 1 more"):
        import_lightemma(tmp_path / "run", tmp_path / "out", lambda line: None)
    write_scene(tmp_path / "run", "scene-0002.json", {"frames": [frame(1)]})
    with pytest.raises(SystemExit) as exited:
        main(["import", "lightemma", str(tmp_path / "run"), "--out", str(tmp_path / "out")])
    assert exited.value.code == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("skipped") == 2 and "frame 1: it is the number 3" in err


# --- 14. prompt files ----------------------------------------------------------------------------
def test_a_deeply_nested_or_huge_prompt_file_is_a_prompt_error(tmp_path):
    path = tmp_path / "deep.yaml"
    path.write_text("prompts: " + DEEP)
    with pytest.raises(PromptError, match="deep.yaml nests lists or mappings too deep"):
        PromptSet.load(path)
    with pytest.raises(PromptError, match="too deep"):
        PromptSet.loads("name: test\nprompts:\n  system: " + DEEP, "upload.yaml")
    path.write_text("prompts: {}\n" + "#" * 2_000_000)
    with pytest.raises(PromptError, match="longer than 1,000,000 characters"):
        PromptSet.load(path)
    laughs = "[&a [x, x, x, x, x, x, x, x, x], " + ", ".join(  # a list of 9**9 items, printed
        f"&{n} [{', '.join([f'*{p}'] * 9)}]" for p, n in zip("abcdefgh", "bcdefghi")) + "]"
    with pytest.raises(PromptError, match="laughs.yaml: name must be text"):
        PromptSet.loads(f"name: {laughs}\nprompts: {{}}\n", "laughs.yaml")
