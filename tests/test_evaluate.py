"""openemma-eval: every sample accounted for, Table 1 recomputed independently, resumable, concurrent."""
import itertools
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from openemma.evaluation.compare import compare, load_results
from openemma.backbones import BACKBONES
from openemma.cli.eval import EvalArgs, main, run
from openemma.evaluation.records import RunRecord
from openemma.metrics import ALL_CONVENTIONS
from openemma.evaluation.results_file import ERRORS, RESULTS, ResultsFile, parse_records, read_records
from openemma.evaluation.samples import eligible_samples, select_scenes
from openemma.data import DatasetError, open_dataset

from .browser import wait_until
from .dataroots import write_motion_dataroot
from .plan_frames import road_image
from .tiny_vlms import build_tiny_vlm

# 26 keyframes: braking then a left turn, so that constant-speed continuation is wrong at places
SPEEDS = np.array([10.0] * 8 + [9.0, 8.0, 7.0, 6.0, 5.0, 5.0, 5.0, 5.5, 6.0, 6.5, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0, 7.0])
CURVS = np.array([0.0] * 12 + [0.02, 0.04, 0.05, 0.05, 0.04, 0.02] + [0.0] * 7)


def write_evaluation_dataroot(r):
    """26 keyframes of braking and a left turn, with a camera image each (API backbones send it)."""
    write_motion_dataroot(r, SPEEDS, CURVS)
    cam = r / "samples" / "CAM_FRONT"
    cam.mkdir(parents=True)
    for i in range(len(SPEEDS) + 1):
        Image.fromarray(road_image(i, (320, 180))).save(cam / f"{i:03d}.jpg")
    return r


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_evaluation_dataroot(tmp_path_factory.mktemp("evalroot"))


def independent_l2(pred, gt):
    """Table 1's numbers computed here from scratch (ST-P3: mean of per-step errors up to t)."""
    pred, gt = np.asarray(pred, float), np.asarray(gt, float)
    if len(pred) < 6 or len(gt) < 6:
        return None
    e = np.sqrt(((pred[:6] - gt[:6]) ** 2).sum(axis=1))
    l1, l2, l3 = e[:2].mean(), e[:4].mean(), e[:6].mean()
    return l1, l2, l3, (l1 + l2 + l3) / 3


def test_kinematic_table_recomputed_from_results(root, tmp_path):
    out = tmp_path / "kin"
    assert run(EvalArgs(out=out, dataroot=root, progress=False)) == 0
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    n_keyframes = len(SPEEDS) + 1
    assert len(lines) == n_keyframes - 20  # 10 past and 10 future keyframes needed
    assert len({l["sample_token"] for l in lines}) == len(lines)
    for l in lines:  # every DESIGN.md field is there
        for key in ("sample_token", "scene_name", "backbone", "method", "prompt_hash", "status", "pairs",
                    "trajectory_xy", "gt_future_xy", "l2", "stages"):
            assert key in l
    scores = [independent_l2(l["trajectory_xy"], l["gt_future_xy"]) for l in lines]
    kept = [s for s in scores if s is not None and s[0] <= 10.0]
    expect = np.mean(kept, axis=0)
    (row,) = [r for r in json.loads((out / "summary.json").read_text()) if r["convention"] == "stp3"]
    assert (row["l2_1s"], row["l2_2s"], row["l2_3s"], row["l2_avg"]) == pytest.approx(tuple(expect), rel=1e-9)
    assert row["n_samples"] == len(lines) and row["n_unparsed"] == 0
    assert row["l2_3s"] > 0.3  # braking and turning: continuing the history is visibly wrong
    md = (out / "summary.md").read_text()
    assert f"| openemma | kinematic | {row['prompt_hash'][:8]} |" in md


def test_rerun_skips_done_samples_and_a_cut_line_is_dropped(root, tmp_path):
    out = tmp_path / "resume"
    run(EvalArgs(out=out, dataroot=root, progress=False, limit=3))
    path = out / RESULTS
    first = path.read_text().splitlines()
    assert len(first) == 3
    with open(path, "a") as fh:  # what a kill in the middle of a write leaves
        fh.write(first[0][: len(first[0]) // 2])
    run(EvalArgs(out=out, dataroot=root, progress=False))
    lines = path.read_text().splitlines()
    tokens = [json.loads(l)["sample_token"] for l in lines]  # every line parses
    assert len(tokens) == len(set(tokens)) == len(SPEEDS) + 1 - 20
    assert lines[:3] == first


def test_an_uploaded_results_text_keeps_its_records_and_counts_the_rest(root, tmp_path):
    out = tmp_path / "upload"
    run(EvalArgs(out=out, dataroot=root, progress=False, limit=2))
    text = (out / RESULTS).read_text()
    on_disk, _ = read_records(out / RESULTS)
    records, bad = parse_records("garbage\n" + text + '{"sample_token": "x"}\n[1, 2]\n')
    assert [r.sample_token for r in records] == [r.sample_token for r in on_disk] and bad == 3
    with pytest.raises(ValueError, match="not a results.jsonl file: none of its 2 lines"):
        parse_records("\x89PNG\n{}\n")


def test_zero_shot_is_another_row_in_the_same_folder(root, tmp_path):
    out = tmp_path / "two"
    run(EvalArgs(out=out, dataroot=root, progress=False))
    run(EvalArgs(out=out, dataroot=root, progress=False, method="zero-shot"))
    rows = json.loads((out / "summary.json").read_text())
    assert sorted({(r["method"], r["convention"]) for r in rows}) == sorted(
        (m, c) for m in ("openemma", "zero-shot") for c in ALL_CONVENTIONS)  # a row per convention
    with pytest.raises(ValueError, match="several experiments match"):
        load_results(out)
    a, _ = load_results(out, "openemma")
    b, _ = load_results(out, "zero-shot")
    c = compare(a, b)
    assert len(c.rows) == len(a) and c.counts["same"] == len(a)  # the kinematic baseline ignores stage 1
    assert "paired samples: 6" in c.markdown()


def test_splits_and_eligibility(root):
    ds = open_dataset(root)
    assert select_scenes(ds) == ["scene-test"]
    with pytest.raises(DatasetError, match="unknown split 'nope'"):
        select_scenes(ds, "nope")
    with pytest.raises(DatasetError, match="no scene of split 'mini_val'"):
        select_scenes(ds, "mini_val")
    e = eligible_samples(ds, ["scene-test"], 10, 10)
    assert e.n_keyframes == len(SPEEDS) + 1 and len(e.samples) == e.n_keyframes - 20
    assert len(eligible_samples(ds, ["scene-test"], 0, 6).samples) == e.n_keyframes - 6


def test_results_file_is_whole_lines_under_threads(tmp_path):
    rf = ResultsFile(tmp_path / RESULTS)
    import threading
    rec = {"sample_token": "x", "scene_name": "s", "backbone": "b", "method": "m", "prompt_hash": "h", "settings": {},
           "payload": "y" * 10000}
    threads = [threading.Thread(target=lambda i=i: rf.write(RunRecord.from_json({**rec, "sample_token": str(i)})))
               for i in range(20)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    rf.close()
    lines = (tmp_path / RESULTS).read_text().splitlines()
    assert sorted(json.loads(l)["sample_token"] for l in lines) == sorted(str(i) for i in range(20))


def _api_args(root, out, server, **kw):
    return EvalArgs(out=out, dataroot=root, progress=False, backbone="openai-compatible", model="test-model",
                    base_url=server.url, **kw)


def test_concurrency_caps_requests_in_flight_and_plans_every_sample_once(root, tmp_path, chat_server):
    chat_server.delay_s = 0.05
    n = 3
    assert run(_api_args(root, tmp_path / "api", chat_server, concurrency=n, min_past=0, min_future=0)) == 0
    lines = [json.loads(l) for l in (tmp_path / "api" / RESULTS).read_text().splitlines()]
    assert len(lines) == len(SPEEDS) + 1
    assert len({l["sample_token"] for l in lines}) == len(lines)
    assert 1 < chat_server.max_in_flight <= n
    assert len(chat_server.requests) == 4 * len(lines)  # 3 stage-1 questions + stage 2, no retries
    assert all(l["status"] == "complete" for l in lines)


def test_killed_run_resumes_with_every_sample_exactly_once(root, tmp_path, chat_server):
    chat_server.delay_s = 0.2
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "openemma.cli.eval", "--out", str(out), "--dataroot", str(root), "--no-progress",
           "--backbone", "openai-compatible", "--model", "test-model", "--base-url", chat_server.url, "--concurrency", "2",
           "--min-past", "0", "--min-future", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    results = out / RESULTS
    try:
        wait_until(lambda: results.exists() and len(results.read_text().splitlines()) >= 3, timeout_s=120,
                   what="a few results lines")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    n_before = len(results.read_text().splitlines())
    assert n_before < len(SPEEDS) + 1  # really killed mid-run
    chat_server.delay_s = 0.0
    assert run(_api_args(root, out, chat_server, concurrency=2, min_past=0, min_future=0)) == 0
    tokens = [json.loads(l)["sample_token"] for l in results.read_text().splitlines()]
    assert len(tokens) == len(set(tokens)) == len(SPEEDS) + 1


def test_unreachable_server_stops_with_errors_and_writes_nothing(root, tmp_path):
    from .browser import free_port
    args = EvalArgs(out=tmp_path / "down", dataroot=root, progress=False, backbone="openai-compatible", model="m",
                    base_url=f"http://127.0.0.1:{free_port()}/v1", min_past=0, min_future=0)
    assert run(args) == 1
    assert (tmp_path / "down" / RESULTS).read_text() == ""


def test_tiny_transformers_model_batches_across_samples(root, tmp_path, tiny_vlm_root):
    out = tmp_path / "tiny"
    args = EvalArgs(out=out, dataroot=root, progress=False, backbone="transformers",
                    model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)), max_new_tokens=8, batch_size=3, limit=3, retries=0)
    assert run(args) == 0
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    assert len(lines) == 3
    for l in lines:
        assert set(l["stages"]) == {"scene_description", "critical_objects", "driving_intent", "trajectory"}
        assert l["stages"]["trajectory"]["prompt_tokens"] > 0
    rows = json.loads((out / "summary.json").read_text())
    assert rows[0]["n_samples"] == 3


def test_carried_intent_reaches_the_next_keyframes_prompt_and_resumes(root, tmp_path):
    out = tmp_path / "carry"
    assert run(EvalArgs(out=out, dataroot=root, progress=False, carry_intent=True, min_past=0, min_future=0,
                        limit=5)) == 0
    run(EvalArgs(out=out, dataroot=root, progress=False, carry_intent=True, min_past=0, min_future=0))
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    ds = open_dataset(root)
    order = {t: i for i, t in enumerate(ds.sample_tokens("scene-test"))}
    lines.sort(key=lambda l: order[l["sample_token"]])
    assert len(lines) == len(SPEEDS) + 1 and lines[0]["previous_intent"] is None
    for before, after in zip(lines, lines[1:]):  # across the resume at keyframe 5 too
        assert after["previous_intent"] == before["intent"]
        assert before["intent"] in after["stages"]["driving_intent"]["prompt"]
        assert after["settings"] == {"carry_intent": True}


def test_one_summary_row_per_setting_and_compare_pairs_them(root, tmp_path):
    out = tmp_path / "settings"
    for kw in ({}, {"detections": "gt"}, {"n_samples": 3, "sample_temperature": 0.5}, {"n_images": 3}):
        assert run(EvalArgs(out=out, dataroot=root, progress=False, **kw)) == 0
    rows = [r for r in json.loads((out / "summary.json").read_text()) if r["convention"] == "stp3"]
    assert sorted(json.dumps(r["settings"], sort_keys=True) for r in rows) == sorted(
        ["{}", '{"detections": "gt"}', '{"n_samples": 3, "temperature": 0.5}', '{"n_images": 3}'])
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    with_boxes = [l for l in lines if l["settings"] == {"detections": "gt"}]
    assert "Objects detected around the car" in with_boxes[0]["stages"]["critical_objects"]["prompt"]
    sampled = [l for l in lines if l["settings"].get("n_samples") == 3]
    assert len(sampled[0]["samples"]) == 3 and "median of 3 of 3" in sampled[0]["message"]
    md = (out / "summary.md").read_text()
    assert "detections=gt" in md and "n_samples=3, temperature=0.5" in md
    a, _ = load_results(out, '"detections": "gt"')
    b, _ = load_results(out, '"n_images": 3')
    assert len(compare(a, b).rows) == len(a)


def test_detector_boxes_fill_the_prompt_and_their_quality_is_recorded(demo_root, tmp_path):
    from openemma.detection.detector2d import DEMO_WEIGHTS
    if not DEMO_WEIGHTS.is_file():
        pytest.skip(f"demo detector weights not found at {DEMO_WEIGHTS}")
    out = tmp_path / "det"
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), detections="detector", limit=2,
                        progress=False)) == 0
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    assert len(lines) == 2 and all(l["settings"] == {"detections": "detector"} for l in lines)
    for l in lines:
        q = l["detection_quality"]
        assert q["n_pred"] > 0 and q["n_gt"] > 0 and 0 <= q["n_tp"] <= min(q["n_pred"], q["n_gt"])
        assert "Objects detected around the car (nearest first)" in l["stages"]["critical_objects"]["prompt"]


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_an_unknown_backbone_is_one_clear_line_and_exit_status_2(capsys):
    with pytest.raises(SystemExit) as exited:
        main(["--backbone", "nope"])
    assert exited.value.code == 2
    assert capsys.readouterr().err == f"openemma-eval: unknown backbone 'nope'; choose one of: {', '.join(BACKBONES)}\n"


def test_flags_alone_run_and_compare_is_a_subcommand_listed_in_help(root, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for argv in (["--out", str(a)], ["run", "--out", str(b)]):  # today's lines, and the subcommand named
        with pytest.raises(SystemExit) as exited:
            main(argv + ["--dataroot", str(root), "--no-progress"])
        assert exited.value.code == 0
    assert _lines(a / RESULTS) and len(_lines(a / RESULTS)) == len(_lines(b / RESULTS))
    capsys.readouterr()
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(a), str(b), "--top", "2"])
    assert exited.value.code == 0
    assert f"paired samples: {len(_lines(a / RESULTS))} (only in A: 0, only in B: 0)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exited:
        main(["--help"])
    assert exited.value.code == 0
    shown = capsys.readouterr().out
    assert "(default: run)" in shown and "compare" in shown


def test_a_hanging_server_costs_a_sample_its_request_timeout_and_the_error_is_in_the_summary(root, tmp_path,
                                                                                            chat_server):
    chat_server.delay_s = 600  # never answers (until the test ends)
    out = tmp_path / "hang"
    t0 = time.perf_counter()
    assert run(_api_args(root, out, chat_server, timeout=0.2, max_retries=1, limit=2)) == 1
    assert time.perf_counter() - t0 < 60  # the defaults wait 120 s x 5 tries per request
    assert (out / RESULTS).read_text() == ""
    errors = _lines(out / ERRORS)
    assert len(errors) == 2 and len({e["sample_token"] for e in errors}) == 2
    assert all("did not answer within 0.2 s (2 tries)" in e["error"] and e["backbone"] == "test-model" for e in errors)
    rows = json.loads((out / "summary.json").read_text())
    assert [(r["n_samples"], r["n_errors"]) for r in rows] == [(0, 2)] * len(ALL_CONVENTIONS)
    md = (out / "summary.md").read_text()
    assert "| Errors |" in md and "| 0 | 0 | 0 | 2 | 0 |" in md
    for e in errors:
        assert f"- `{e['sample_token']}` (scene-test): BackboneError: test-model: {chat_server.url} did not answer" in md


def test_the_sample_deadline_covers_every_stage_and_retry_and_the_run_goes_on(root, tmp_path, chat_server):
    answer, calls = chat_server.reply, itertools.count()

    def first_request_hangs(body):
        if next(calls) == 0:
            chat_server.closed.wait(600)
        return answer(body)
    chat_server.reply = first_request_hangs
    out = tmp_path / "deadline"
    t0 = time.perf_counter()
    assert run(_api_args(root, out, chat_server, max_retries=10, sample_deadline=1.0, limit=3)) == 1
    assert time.perf_counter() - t0 < 60
    (error,) = _lines(out / ERRORS)
    assert error["error"] == "DeadlineExceeded: no plan within the sample deadline of 1 s (all stages and retries)"
    done = _lines(out / RESULTS)
    assert len(done) == 2 and all(r["status"] == "complete" for r in done)  # the next samples were planned
    (row, *_) = json.loads((out / "summary.json").read_text())
    assert (row["n_samples"], row["n_errors"]) == (2, 1)
    assert f"`{error['sample_token']}` (scene-test): DeadlineExceeded" in (out / "summary.md").read_text()
    # the next run retries the failed sample; its results line supersedes the error
    assert run(_api_args(root, out, chat_server, sample_deadline=5.0, limit=3)) == 0
    (row, *_) = json.loads((out / "summary.json").read_text())
    assert (row["n_samples"], row["n_errors"]) == (3, 0)
    assert "### Samples that failed with an error" not in (out / "summary.md").read_text()


def test_summary_has_a_row_per_convention_and_prints_the_chosen_ones(root, tmp_path, capsys):
    out = tmp_path / "conv"
    assert run(EvalArgs(out=out, dataroot=root, progress=False, limit=3, conventions=("lightemma",))) == 0
    rows = {r["convention"]: r for r in json.loads((out / "summary.json").read_text())}
    assert set(rows) == set(ALL_CONVENTIONS)
    assert rows["lightemma"]["ade"] >= 0 and 0 <= rows["lightemma"]["miss_rate_2m"] <= 1
    assert "ade" not in rows["stp3"] and rows["stp3"]["n_samples"] == 3
    printed = capsys.readouterr().out
    assert "LightEMMA convention" in printed and "ST-P3 convention" not in printed
    md = (out / "summary.md").read_text()
    assert all(t in md for t in ("ST-P3 convention", "UniAD convention", "LightEMMA convention",
                                 "original OpenEMMA code's convention"))


def test_the_printout_of_a_kinematic_run_has_no_nan(root, tmp_path, capsys):
    assert run(EvalArgs(out=tmp_path / "k", dataroot=root, progress=False, limit=2)) == 0
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and "no tokens generated (this backbone reports none)" in out


def test_the_lightemma_method_brings_its_windows_horizon_and_convention(root, tmp_path, capsys):
    out = tmp_path / "le"
    assert run(EvalArgs(out=out, dataroot=root, progress=False, method="lightemma", limit=2,
                        conventions=("lightemma",))) == 0
    printed = capsys.readouterr().out
    assert ">= 6 past and >= 6 future keyframes" in printed
    lines = [json.loads(l) for l in (out / RESULTS).read_text().splitlines()]
    assert len(lines) == 2 and all(l["n_future"] == 6 and l["convention"] == "lightemma" for l in lines)
    assert all(len(l["pairs"]) == 6 and l["status"] == "complete" for l in lines)
    assert set(lines[0]["stages"]) == {"scene_description", "driving_intent", "trajectory"}
