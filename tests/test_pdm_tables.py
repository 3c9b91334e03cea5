"""NAVSIM's PDM terms in the tables (summary.json/.md, compare) and the ego-status baseline beside every run
(issue 26, items 3 and 4): means say over how many records they are, absent terms are "–" (never 0 or NaN),
records written before the PDM terms still load, the baseline's row and each run's gain over it."""
from __future__ import annotations

import json
import math

import pytest

from openemma.cli.eval import EvalArgs, main, run
from openemma.evaluation.baseline import KINEMATIC_NAME, baseline_records, gains
from openemma.evaluation.pdm_columns import mean_cell, pdm_columns
from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import RESULTS, read_records
from openemma.evaluation.summary import BASELINE_JSON, summary_markdown, summary_rows

GT = [[5.0 * (i + 1), 0.0] for i in range(10)]  # 10 m/s straight ahead


def _pdm(pdms, ec=None, filtered=()):
    terms = {k: {"value": 1.0} for k in ("NC", "DAC", "DDC", "TTC", "EP", "LK", "HC")}
    terms["EC"] = {"value": ec, "why_absent": "" if ec is not None else "no plan of the same run at the keyframe before"}
    return {"terms": terms, "pdms": pdms, "epdms": pdms, "left_out": ["TLC"] + ["EC"] * (ec is None),
            "human_filtered": list(filtered), "horizon_s": 4.0}


def _record(token: str, speed: float, **extra) -> RunRecord:
    return RunRecord.from_json({
        "sample_token": token, "scene_name": "scene-0001", "backbone": "m", "method": "openemma", "prompt_hash": "p0",
        "settings": {}, "status": "complete", "pairs": [[speed, 0.0]] * 10,
        "trajectory_xy": [[speed * 0.5 * (i + 1), 0.0] for i in range(10)], "gt_future_xy": GT,
        "past_speed_mps": [8.0, 9.0], "past_curvature_per_m": [0.0, 0.0], **extra})


def test_means_say_over_how_many_records_and_absent_terms_are_dashes():
    records = [_record("t0", 10.0, pdm=_pdm(0.8, ec=0.0, filtered=["DAC"])), _record("t1", 10.0, pdm=_pdm(0.6)),
               _record("t2", 10.0)]  # written before the PDM terms: no `pdm`
    assert records[2].pdm == {} and records[2].invalid_fields == []
    cols = pdm_columns(records)
    assert (cols["pdms"], cols["n_pdms"]) == (pytest.approx(0.7), 2)
    assert (cols["pdm_EC"], cols["n_pdm_EC"]) == (0.0, 1)  # a failing EC is 0, the absent one is left out
    assert (cols["n_pdm_scored"], cols["n_pdm_human_filtered"], cols["pdm_human_filtered_terms"]) == (2, 1, {"DAC": 1})
    assert mean_cell(cols["pdm_EC"], cols["n_pdm_EC"]) == "0.000 (1)"
    old = pdm_columns(records[2:])
    assert old["pdms"] is None and old["n_pdms"] == 0 and mean_cell(old["pdms"], old["n_pdms"]) == "–"
    md = summary_markdown(summary_rows(records[2:]))
    table = md[md.index("### NAVSIM PDM score"):].splitlines()
    row = next(line for line in table if line.startswith("| openemma | m |"))
    assert row.split(" | ")[4:13] == ["–"] * 9 and "nan" not in md.lower() and "| 0.000" not in row


def test_the_baseline_row_comes_first_and_each_run_gains_over_it_on_the_frames_both_score():
    exact = [_record(f"t{i}", 10.0, pdm=_pdm(0.9)) for i in range(3)]
    base = baseline_records(exact)
    assert [b.pairs for b in base] == [[[9.0, 0.0]] * 10] * 3 and all(b.pdm == {} for b in base)  # no dataset
    g = gains(exact, base, "stp3")
    assert g["n_l2_gain"] == 3 and g["l2_avg_gain_m"] > 0  # the exact plan beats holding 9 m/s
    assert g["pdms_gain"] is None and g["n_pdms_gain"] == 0  # the baseline has no PDM terms here
    rows = summary_rows(exact, baseline=base)
    stp3 = [r for r in rows if r["convention"] == "stp3"]
    assert [r["is_baseline"] for r in stp3] == [True, False]
    assert stp3[1]["l2_avg_gain_m"] == pytest.approx(stp3[0]["l2_avg"] - stp3[1]["l2_avg"])
    md = summary_markdown(rows)
    assert f"| {KINEMATIC_NAME} | baseline | – | – |" in md
    assert f"| +{stp3[1]['l2_avg_gain_m']:.3f} (3) |" in md
    pdm_row = next(line for line in md.splitlines() if line.startswith("| openemma | m |") and "0.900 (3)" in line)
    assert pdm_row.split(" | ")[5] == "–"  # PDMS gain: the baseline has none


@pytest.fixture(scope="module")
def demo_run(demo_root, tmp_path_factory):
    """Eight demo keyframes planned with the kinematic backbone (one planning group)."""
    out = tmp_path_factory.mktemp("pdm-eval")
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), limit=8, progress=False)) == 0
    return out


def test_openemma_eval_records_and_summarises_the_pdm_terms_and_the_baseline(demo_run):
    records, bad = read_records(demo_run / RESULTS)
    assert bad == 0 and len(records) == 8 and all(r.pdm["pdms"] is not None for r in records)
    ec = [r.pdm["terms"]["EC"]["value"] for r in records]
    assert all(v is not None for v in ec[1:])  # each keyframe after the first has its predecessor's plan
    (row,) = [r for r in json.loads((demo_run / "summary.json").read_text()) if r["convention"] == "stp3"]
    assert row["n_pdms"] == 8 and 0 <= row["pdms"] <= 1 and row["n_pdm_EC"] == sum(v is not None for v in ec)
    (base,) = [r for r in json.loads((demo_run / BASELINE_JSON).read_text()) if r["convention"] == "stp3"]
    # the kinematic backbone holds the last history pair (written to 3 decimals): it is the baseline, and gains
    # nothing over it beyond that rounding
    assert base["method"] == KINEMATIC_NAME and base["pdms"] == pytest.approx(row["pdms"], abs=1e-3)
    assert row["l2_avg_gain_m"] == pytest.approx(0.0, abs=1e-3) and row["pdms_gain"] == pytest.approx(0.0, abs=1e-3)
    md = (demo_run / "summary.md").read_text()
    assert f"| {KINEMATIC_NAME} | baseline |" in md and "| +0.000 (8) |" in md


def test_a_resumed_run_takes_ec_from_the_stored_plan_of_the_keyframe_before(demo_root, tmp_path):
    out = tmp_path / "resumed"
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), limit=1, progress=False)) == 0
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), limit=2, progress=False,
                        baseline="none")) == 0
    first, second = read_records(out / RESULTS)[0]
    assert first.pdm["terms"]["EC"]["value"] is None and second.pdm["terms"]["EC"]["value"] is not None
    assert not (out / BASELINE_JSON).exists() and KINEMATIC_NAME not in (out / "summary.md").read_text()


def test_compare_prints_the_baseline_with_its_pdms_given_the_dataset_and_dashes_without(demo_run, demo_root, capsys):
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(demo_run)])
    assert exited.value.code == 0
    without = capsys.readouterr().out
    base = next(line for line in without.splitlines() if line.startswith(f"| {KINEMATIC_NAME} |"))
    assert base.split(" | ")[10:12] == ["–", "–"] and "give --dataroot" in without  # PDMS, EPDMS
    with pytest.raises(SystemExit) as exited:
        main(["compare", str(demo_run), "--dataroot", str(demo_root)])
    shown = capsys.readouterr().out
    lines = [line for line in shown.splitlines() if line.startswith("| ") and line.count("|") == 15]
    base, model = (next(line for line in lines if line.startswith(f"| {name}")) for name in (KINEMATIC_NAME, "kinematic"))
    assert base.split(" | ")[10] == model.split(" | ")[10] != "–"  # the same plans, the same PDMS
    assert model.split(" | ")[12:14] == ["+0.000 (8)", "+0.000 (8) |"]  # gains in L2 avg and PDMS
    assert "give --dataroot" not in shown


def test_imported_lightemma_runs_show_dashes_for_the_pdm_terms(lightemma_sample):
    """LightEMMA plans 3 s (NAVSIM scores 4 s) and no dataset is at hand on import: every PDM cell is "–" (on three
    scenes of each shared run: conftest)."""
    records = lightemma_sample.records
    rows = summary_rows(records, baseline=baseline_records(records))
    stp3 = [r for r in rows if r["convention"] == "stp3"]
    assert all(r["n_pdms"] == 0 and r["pdms"] is None for r in stp3)
    assert all(r["n_l2_gain"] > 0 and math.isfinite(r["l2_avg_gain_m"]) for r in stp3 if not r["is_baseline"])
