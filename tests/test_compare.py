"""`openemma-eval compare`: one row per run best first, common frames, the kinematic baseline, frame names."""
from __future__ import annotations

from pathlib import Path

import pytest

from openemma.cli.eval import main
from openemma.evaluation.compare import KINEMATIC_NAME, compare, compare_all, kinematic_score, load_runs
from openemma.evaluation.records import RunRecord, dumps
from openemma.evaluation.results_file import RESULTS
from openemma.metrics import score

GT = [[5.0 * (i + 1), 0.0] for i in range(10)]  # 10 m/s straight ahead


def _record(token: str, backbone: str, speed: float | None, scene: str = "scene-0001", **extra) -> RunRecord:
    """A frame planned at a constant `speed` (None: nothing parsed); its history ends at 9 m/s."""
    return RunRecord.from_json({
        "sample_token": token, "scene_name": scene, "backbone": backbone, "method": "openemma",
        "prompt_hash": "p0", "settings": {}, "status": "none" if speed is None else "complete",
        "pairs": [] if speed is None else [[speed, 0.0]] * 10, "gt_future_xy": GT,
        "past_speed_mps": [8.0, 9.0], "past_curvature_per_m": [0.0, 0.0], **extra})


def _write(folder: Path, records: list[RunRecord]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RESULTS).write_text("".join(dumps(r) + "\n" for r in records))
    return folder


@pytest.fixture
def folders(tmp_path) -> tuple[Path, Path]:
    """One folder of two experiments (exact, slow) on t0..t3, another of one (late: t3 unparsed, t4 its own)."""
    tokens = [f"t{i}" for i in range(4)]
    one = _write(tmp_path / "one", [_record(t, "exact", 10.0) for t in tokens] +
                 [_record(t, "slow", 8.0) for t in tokens])
    two = _write(tmp_path / "two", [_record(t, "late", 9.0) for t in tokens[:3]] +
                 [_record("t3", "late", None), _record("t4", "late", 9.0)])
    return one, two


def test_one_row_per_run_best_first_each_on_the_frames_it_parsed(folders):
    table = compare_all(load_runs(folders))
    assert [r.name for r in table.rows] == ["exact · openemma", "late · openemma", "slow · openemma"]
    assert table.n_frames == 5 and table.n_common is None
    exact, late, slow = table.rows
    assert exact.summary.l2_avg == pytest.approx(0.0, abs=1e-9) and slow.summary.l2_avg > late.summary.l2_avg > 0
    assert (late.summary.n_scored, late.n_unparsed, late.n_frames) == (4, 1, 5)
    md = table.markdown()
    assert "| late · openemma |" in md and "| 4 | 1 of 5 |" in md and "Failure rate" in md
    # frame by frame: the first run given against each other one, in the table's order
    assert [(c.name_a, c.name_b) for c in table.comparisons] == [("exact · openemma", "late · openemma"),
                                                                  ("exact · openemma", "slow · openemma")]
    assert table.comparisons[1].counts["worse"] == 4


def test_common_scores_every_run_on_the_frames_all_of_them_parsed(folders):
    table = compare_all(load_runs(folders), common=True)
    assert table.n_common == 3 and all(r.summary.n_scored == 3 for r in table.rows)
    assert next(r for r in table.rows if r.name.startswith("late")).n_unparsed == 1
    assert "every run scored on the 3 frames that every run parsed (of 5)" in table.markdown()
    assert all(len(c.rows) == 3 and c.unpaired_a == c.unpaired_b == 0 for c in table.comparisons)


def test_the_kinematic_baseline_holds_each_frames_last_history_pair(folders):
    runs = load_runs(folders, convention="lightemma")
    table = compare_all(runs, common=True, baseline="kinematic")
    base = next(r for r in table.rows if r.name == KINEMATIC_NAME)
    held = score([[9.0, 0.0]] * 6, GT, "lightemma")  # LightEMMA's horizon: six steps
    assert base.summary.l2_1s == pytest.approx(held["1s"]) and base.summary.l2_3s == pytest.approx(held["3s"])
    assert base.summary.n_scored == table.n_common == 3
    assert kinematic_score(runs[0].records["t0"], "stp3") == score([[9.0, 0.0]] * 10, GT, "stp3")
    assert {c.name_a for c in table.comparisons} == {KINEMATIC_NAME} and len(table.comparisons) == 3
    assert "Miss rate (2 m)" in table.markdown()


def test_select_filters_experiments_and_an_unmatched_one_is_a_clear_error(folders):
    assert [r.name for r in load_runs([folders[0]], "slow")] == ["slow · openemma"]
    with pytest.raises(ValueError, match="no experiment matches 'nope'"):
        load_runs(folders, "nope")


def test_frames_are_named_by_scene_and_keyframe_index(tmp_path):
    stored = [_record("aaaaaaaaaa", "m", 10.0, frame_index=7), _record("bbbbbbbbbb", "m", 10.0, frame_index=8)]
    placed = [_record("cccccccccc", "m", 10.0), _record("dddddddddd", "m", 10.0, scene="scene-0002"),
              _record("eeeeeeeeee", "m", 10.0)]
    c = compare(stored + placed, [_record(r.sample_token, "n", 12.0, scene=r.scene_name, **r.extra)
                                  for r in stored + placed])
    assert {r["frame"] for r in c.rows} == {"scene-0001 #7 (aaaaaaaa)", "scene-0001 #8 (bbbbbbbb)",
                                            "scene-0001 #2 (cccccccc)", "scene-0002 #0 (dddddddd)",
                                            "scene-0001 #3 (eeeeeeee)"}
    assert "| scene-0001 #7 (aaaaaaaa) | 0.00 |" in c.markdown()


def test_identical_inputs_print_no_improved_or_worsened_rows(folders, capsys):
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(folders[1]), str(folders[1]), "--baseline", "none"])
    assert exited.value.code == 0
    out = capsys.readouterr().out
    assert "| late · openemma · p0 · " in out and "[2]" in out  # the same file twice: told apart by number
    assert "| same | 4 |" in out and "| neither scored | 1 |" in out
    assert "most improved" not in out and "most worsened" not in out


def test_the_shared_lightemma_runs_with_the_baseline_on_common_frames(lightemma_imported, capsys):
    """On the three published runs, imported once per test run (conftest; `import` itself: test_lightemma_import)."""
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(lightemma_imported.folder), "--common", "--convention", "lightemma",
              "--baseline", "kinematic"])
    assert exited.value.code == 0
    shown = capsys.readouterr().out
    table = shown[shown.index("Convention: lightemma"):]
    rows = [line for line in table.splitlines() if line.startswith("| ") and line.count("|") == 13][1:]
    assert [line.split(" | ")[0][2:] for line in rows] == [
        "gpt-4o · lightemma", KINEMATIC_NAME, "qwen2.5-7b · lightemma", "llama-3.2-11b · lightemma"]
    base = [float(v) for v in rows[1].split(" | ")[1:4]]
    assert base == pytest.approx([0.29, 0.95, 2.05], abs=0.015)  # LightEMMA's constant-velocity baseline
    assert "every run scored on the 3889 frames that every run parsed (of 3908)" in table


def test_the_safety_footnote_names_the_baseline_row_only_where_it_is_shown_and_its_cells_are_dashes(tmp_path):
    hit_at_2s = {"steps": [False] * 3 + [True] * 7, "first_step": 4, "gt_steps": [False] * 10, "gt_first_step": None}
    one = _write(tmp_path / "one", [_record(f"t{i}", "m", 10.0, collision=hit_at_2s) for i in range(2)])
    with_baseline = compare_all(load_runs([one]), baseline="kinematic")
    md = with_baseline.markdown()
    rows = {r.name: r for r in with_baseline.rows}
    assert rows["m · openemma"].safety and not rows[KINEMATIC_NAME].safety
    baseline_line = next(line for line in md.splitlines() if line.startswith(f"| {KINEMATIC_NAME} |"))
    assert baseline_line.split(" | ")[8:10] == ["–", "–"]  # the footnote's claim: its plans were not checked
    assert f"and in the row '{KINEMATIC_NAME}': its plans are made here" in md
    assert "plans are made here" not in compare_all(load_runs([one])).markdown()
