"""Every script of examples/ runs as a user runs it, on the demo dataset, and prints what it promises.

Each runs in a subprocess (it inherits the test run's OPENEMMA_CACHE from conftest, so the demo
dataset is reused, not rebuilt) from an empty working folder that must stay empty: an example that
wrote into its working folder would write into the repo when run from the repo root.
"""
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from openemma.data import open_dataset

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NUMBER = r"(\d+\.\d+)"


@pytest.fixture
def run_example(demo_root, tmp_path):
    """Run examples/NAME.py with arguments; returns its stdout after checking it exited 0 and wrote nothing in cwd."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()

    def run(name: str, *args: str) -> str:
        proc = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), *args], cwd=cwd, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert not list(cwd.iterdir()), f"{name} wrote into its working folder"
        return proc.stdout
    return run


def test_every_example_opens_with_a_docstring_and_is_short():
    files = sorted(EXAMPLES.glob("*.py"))
    assert {p.stem for p in files} == {"open_a_scene", "plan_a_keyframe", "score_a_results_file", "record_a_video",
                                       "add_your_own_backbone", "import_a_lightemma_run"}
    for path in files:
        text = path.read_text()
        assert text.startswith('"""') and "Demonstrates:" in text, path.name
        assert 20 <= len(text.splitlines()) <= 60, path.name


def test_open_a_scene(run_example, demo_root):
    out = run_example("open_a_scene", "--scene", "scene-0002", "--keyframe", "20")
    ds = open_dataset(demo_root)
    token = ds.sample_tokens("scene-0002")[20]
    frame, motion = ds.frame(token), ds.ego_motion(token)
    assert "scene-0004: 40 keyframes. Night" in out and "scene-0002, keyframe 20: image 1600x900" in out
    assert f"LiDAR: {len(frame.points_ego)} points" in out and "nearest: " in out
    boxes = re.search(r"^boxes: (.*)$", out, re.MULTILINE).group(1)  # "9 vehicle.car, 5 human.pedestrian.adult, ..."
    assert sum(int(part.split()[0]) for part in boxes.split(", ")) == len(frame.gt_boxes)
    assert f"ego: {motion.n_past} past keyframes, now {motion.speed_mps:.2f} m/s" in out


def test_plan_a_keyframe(run_example):
    out = run_example("plan_a_keyframe")
    for stage in ("scene_description", "critical_objects", "driving_intent", "trajectory"):
        assert f"[{stage}, " in out
    assert "parse status: complete" in out and len(re.findall(r"t = \d\.\d s: ", out)) == 10
    l2 = re.search(rf"L2 \(ST-P3\): 1s {NUMBER} m, 2s {NUMBER} m, 3s {NUMBER} m", out)
    assert l2 and 0 < float(l2.group(1)) < float(l2.group(2)) < float(l2.group(3)) < 10  # a braking car: grows


def test_score_a_results_file(run_example, tmp_path):
    out = run_example("score_a_results_file", "--out", str(tmp_path / "eval"), "--limit", "4")
    records = [json.loads(line) for line in (tmp_path / "eval" / "results.jsonl").read_text().splitlines()]
    assert len(records) == 4
    for rec in records:
        assert re.search(rf"^{rec['sample_token'][:8]} complete ( +\| ( *{NUMBER}){{4}}){{2}}$", out, re.MULTILINE)
    # its own scores, averaged, are the file's summary (the kinematic baseline: every sample scored)
    mean = [float(x) for x in re.search(r"^mean .*$", out, re.MULTILINE).group(0).split()[1:] if x != "|"]
    rows = {r["convention"]: r for r in json.loads((tmp_path / "eval" / "summary.json").read_text())}
    expected = [rows[c][f"l2_{h}"] for c in ("stp3", "uniad") for h in ("1s", "2s", "3s", "avg")]
    assert mean == pytest.approx(expected, abs=0.006)


def test_record_a_video(run_example, tmp_path):
    out = run_example("record_a_video", "--out", str(tmp_path / "videos"), "--frames", "4")
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert f"wrote {video}: 4 frames" in out
    cap = cv2.VideoCapture(str(video))
    frames = []
    while (read := cap.read())[0]:
        frames.append(read[1])
    assert len(frames) == 4 and frames[0].shape == (540, 960, 3) and all(f.std() > 20 for f in frames)


def test_add_your_own_backbone(run_example):
    out = run_example("add_your_own_backbone")
    ours = re.search(rf"constant-acceleration: parse status complete, .* avg {NUMBER} m", out)
    kinematic = re.search(rf"kinematic: parse status complete, .* avg {NUMBER} m", out)
    assert ours and kinematic
    assert float(ours.group(1)) < 0.5 < float(kinematic.group(1))  # braking: it keeps up, constant speed does not


def test_import_a_lightemma_run(run_example):
    runs = Path(__file__).resolve().parents[2] / "shared" / "lightemma-runs" / "gpt-4o"
    if not (runs / "output").is_dir():
        pytest.skip(f"the shared LightEMMA runs are not at {runs}")
    out = run_example("import_a_lightemma_run", str(runs), "--scenes", "2")
    assert re.search(r"gpt-4o: \d+ frames, statuses \{'complete': \d+", out)
    for convention in ("stp3", "uniad", "lightemma", "openemma-reference"):
        assert re.search(rf"{convention}: L2 {NUMBER} / {NUMBER} / {NUMBER} m", out), out
