"""Importing published LightEMMA runs: one record per frame, nothing dropped, idempotent, clear errors."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from openemma.cli.eval import main
from openemma.evaluation.lightemma import NotALightEMMARun, import_lightemma
from openemma.evaluation.results_file import RESULTS, read_records

MODELS = ("gpt-4o", "qwen-2.5-7b", "llama-3.2-11b")


@pytest.fixture(scope="module")
def runs(lightemma_runs) -> Path:
    return lightemma_runs


def _imported(lightemma_imported, folder: str) -> tuple[tuple[str, int, int], list, int]:
    """What importing the shared runs once (conftest) gave for one model folder: its (model, frames, written),
    its records in file order, and the unreadable lines of the whole file."""
    model = lightemma_imported.counts[folder][0]
    return (lightemma_imported.counts[folder], [r for r in lightemma_imported.records if r.backbone == model],
            lightemma_imported.n_bad)


def _frames(folder: Path) -> list[dict]:
    return [f for p in sorted((folder / "output").glob("scene-*.json")) for f in json.loads(p.read_text())["frames"]]


def test_every_frame_of_a_model_becomes_one_record(runs, lightemma_imported):
    (model, n_frames, n_written), records, bad = _imported(lightemma_imported, "gpt-4o")
    frames = _frames(runs / "gpt-4o")
    assert (model, n_frames, n_written, bad) == ("gpt-4o", len(frames), len(frames), 0) and len(frames) == 3908
    assert [r.sample_token for r in records] == [f["sample_token"] for f in frames]
    assert not any(r.invalid_fields for r in records)  # every field of published answers has its type
    first, frame = records[0], frames[0]
    assert (first.method, first.backbone, first.scene_name) == ("lightemma", "gpt-4o", "scene-0077")
    assert first.stages["trajectory"].output == frame["inference"]["pred_actions_str"]
    assert first.stages["scene_description"].completion_tokens == frame["token_usage"]["scene_prompt"]["output"]
    assert first.stages["driving_intent"].seconds == pytest.approx(frame["time_usage"]["intent_prompt"])
    assert first.past_speed_mps == [v for v, _ in frame["ego_info"]["obs_actions"]]
    assert first.gt_future_xy == frame["ego_info"]["gt_positions"]
    assert first.extra["image_name"] == frame["image_name"] and first.extra["frame_index"] == 0
    assert first.status == "complete" and len(first.trajectory_xy) == 6
    statuses = {r.status for r in records}
    assert statuses <= {"complete", "partial", "none", "invalid"} and "complete" in statuses


def test_importing_again_adds_nothing(runs, tmp_path):
    model_dir = tmp_path / "run" / "gpt-4o" / "output"
    model_dir.mkdir(parents=True)
    for name in ("scene-0077.json", "scene-0078.json"):
        shutil.copy(runs / "gpt-4o" / "output" / name, model_dir / name)
    out = tmp_path / "out"
    (_, n, written), = import_lightemma(tmp_path / "run", out)
    before = (out / RESULTS).read_bytes()
    (_, n_again, written_again), = import_lightemma(tmp_path / "run", out)
    assert written == n > 0 and (n_again, written_again) == (n, 0)
    assert (out / RESULTS).read_bytes() == before


def test_the_command_imports_every_model_of_a_folder_and_writes_the_summary(runs, tmp_path, capsys):
    run = tmp_path / "runs"
    for model in MODELS:
        (run / model / "output").mkdir(parents=True)
        shutil.copy(runs / model / "output" / "scene-0077.json", run / model / "output")
    with pytest.raises(SystemExit) as exited:
        main(["import", "lightemma", str(run), "--out", str(tmp_path / "out")])
    assert exited.value.code == 0
    rows = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert sorted({r["backbone"] for r in rows}) == ["gpt-4o", "llama-3.2-11b", "qwen2.5-7b"]
    assert all(r["method"] == "lightemma" for r in rows)
    assert "| lightemma | gpt-4o |" in capsys.readouterr().out


def test_a_folder_that_is_not_a_lightemma_run_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "output").mkdir()
    (tmp_path / "output" / "notes.txt").write_text("hello")
    with pytest.raises(NotALightEMMARun, match="not a LightEMMA run: expected output/scene-"):
        import_lightemma(tmp_path, tmp_path / "out")
    (tmp_path / "output" / "scene-0001.json").write_text("{not json")
    with pytest.raises(NotALightEMMARun, match="scene-0001.json is not a LightEMMA scene file"):
        import_lightemma(tmp_path, tmp_path / "out")
    with pytest.raises(SystemExit) as exited:
        main(["import", "lightemma", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")])
    assert "is not a folder" in str(exited.value.code)


def test_each_record_is_scored_in_every_convention_as_lightemma_scores_it(runs, tmp_path):
    import ast
    import numpy as np
    from openemma.metrics import ALL_CONVENTIONS
    model_dir = tmp_path / "run" / "output"
    model_dir.mkdir(parents=True)
    shutil.copy(runs / "qwen-2.5-7b" / "output" / "scene-0077.json", model_dir)
    import_lightemma(tmp_path / "run", tmp_path / "out")
    records, _ = read_records(tmp_path / "out" / RESULTS)
    frames = _frames(tmp_path / "run")
    for rec, frame in zip(records, frames):
        assert set(rec.l2_by_convention) == set(ALL_CONVENTIONS)
        pairs = ast.literal_eval(frame["inference"]["pred_actions_str"])
        x = y = h = 0.0
        points = []
        for v, k in pairs:  # LightEMMA's recipe: move, then turn
            x, y = x + v * np.cos(h) * 0.5, y + v * np.sin(h) * 0.5
            h += k * v * 0.5
            points.append((x, y))
        err = np.linalg.norm(np.array(points) - np.array(frame["ego_info"]["gt_positions"]), axis=1)
        got = rec.l2_by_convention["lightemma"]
        assert got["1s"] == pytest.approx(err[:2].mean(), abs=1e-6)
        assert got["3s"] == pytest.approx(err[4:6].mean(), abs=1e-6)
        assert got["ade"] == pytest.approx(err.mean(), abs=1e-6) and got["fde"] == pytest.approx(err[-1], abs=1e-6)


def test_implausible_answers_are_scored_as_written_counted_and_can_be_excluded(lightemma_imported):
    """Qwen2.5-VL 'reverses' to a stop in 30 answers (negative speeds): peers score them as written."""
    from openemma.evaluation.summary import summary_rows
    _, records, _ = _imported(lightemma_imported, "qwen-2.5-7b")
    flagged = [r for r in records if r.implausible]
    assert len(flagged) == 30 and all(r.status == "complete" for r in flagged)
    assert all("below 0 m/s" in r.implausible[0] for r in flagged)
    scored = {r["convention"]: r for r in summary_rows(records)}
    excluded = {r["convention"]: r for r in summary_rows(records, exclude_implausible=True)}
    assert scored["lightemma"]["n_implausible"] == excluded["lightemma"]["n_implausible"] == 30
    assert scored["lightemma"]["n_samples"] == 3908 and excluded["lightemma"]["n_samples"] == 3908 - 30
