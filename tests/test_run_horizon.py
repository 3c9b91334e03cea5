"""A run's pair count, status and scores follow its own method's horizon and convention (RunRecord.n_future
and .convention) everywhere the inspector and the video show a run: the Results panel's table and header,
the comparison's rows, the strip's cell, the run and results-file labels, the imported view and the video
caption. Records are planned with the real planner (lightemma over an OpenAI-compatible test server,
openemma with the kinematic backbone), and one is built from a file's fields alone."""
from __future__ import annotations

import pytest

from inspector.controllers.scene_run import cell_of, table_conventions
from inspector.panels import imported_panel, results_file_panel
from inspector.panels.results_panel import ResultsPanel, differences_html, metrics_html, pairs_markdown
from inspector.run_store import Run, l2_avg_text, parse_text, run_conventions, run_scores
from inspector.tab_types import Compared
from openemma.backbones import load_backbone
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import RunRecord
from openemma.metrics import finite, format_m, score
from openemma.planner import METHOD_SPECS, Planner
from openemma.render.composition import l2_text

from .chat_server import user_text

LIGHT_PAIRS = [(6.0 + 0.3 * i, 0.01) for i in range(6)]  # not the history: the conventions score it apart


def pairs_answer(pairs) -> str:
    return "Final answer: [" + ", ".join(f"({v:.2f}, {k:.4f})" for v, k in pairs) + "]"


def plan_lightemma(ds, chat, pairs) -> RunRecord:
    """One keyframe planned with the lightemma method; the server answers the trajectory with `pairs`."""
    chat.reply = lambda body: pairs_answer(pairs) if "Final answer" in user_text(body) else "A clear road ahead."
    bb = load_backbone("openai-compatible", model="m", base_url=chat.url, api_key_env=None, backoff_s=0.01)
    token = ds.sample_tokens("scene-test")[8]  # 5 s of ground truth ahead
    return plan_records(ds, Planner(bb, method="lightemma", retries=0), [token])[0].record


@pytest.fixture(scope="module")
def light(ds, chat) -> RunRecord:
    return plan_lightemma(ds, chat, LIGHT_PAIRS)


@pytest.fixture(scope="module")
def ours(ds) -> RunRecord:
    """The openemma method on the same keyframe (the kinematic backbone: 10 pairs)."""
    token = ds.sample_tokens("scene-test")[8]
    return plan_records(ds, Planner(load_backbone(), method="openemma"), [token])[0].record


def row_of(html: str, name: str) -> list[str]:
    """The `<tr>` rows of a table that name `name`, in order."""
    return [row for row in html.split("<tr>")[1:] if f"■ {name}<" in row]


def test_a_lightemma_run_holds_six_pairs_in_its_convention(light, ours):
    assert (light.n_future, light.convention, len(light.pairs)) == (6, "lightemma", 6) and light.status == "complete"
    assert (ours.n_future, ours.convention, len(ours.pairs)) == (10, "stp3", 10)
    assert parse_text(light) == "parsed: 6 of 6 pairs" and parse_text(ours) == "parsed: 10 of 10 pairs"
    assert run_conventions(light) == ("lightemma", "stp3", "uniad") == table_conventions("lightemma")
    assert run_conventions(ours) == ("stp3", "uniad") == table_conventions("openemma")
    assert run_scores(light) == light.l2_by_convention["lightemma"] and run_scores(ours) == ours.l2
    own, stp3 = run_scores(light), run_scores(light, "stp3")
    assert stp3 == light.l2 and all(finite(own[h]) is not None for h in ("1s", "2s", "3s"))
    assert format_m(own["3s"]) != format_m(stp3["3s"])  # the conventions differ on this plan: the checks below can tell


def test_the_results_table_and_header_count_the_method_s_pairs_and_lead_with_its_convention(light, ours):
    html = metrics_html([("prediction", "#000", light)])
    rows = row_of(html, "prediction")
    assert [r.split("</td><td>")[1] for r in rows] == ["LightEMMA", "ST-P3", "UniAD"]
    own = run_scores(light)
    assert all(f"<td>{format_m(own[h])}</td>" in rows[0] for h in ("1s", "2s", "3s", "avg"))
    assert "parsed: 6 of 6 pairs" in rows[0] and "10 of 10" not in html
    assert "parsed: 6 of 6 pairs" in ResultsPanel._header(light)
    assert "parsed: 10 of 10 pairs" in ResultsPanel._header(ours)
    ours_rows = row_of(metrics_html([("prediction", "#000", ours)]), "prediction")
    assert [r.split("</td><td>")[1] for r in ours_rows] == ["ST-P3", "UniAD"]
    # beyond two runs, the later ones get their own convention's row only
    many = metrics_html([("prediction", "#000", ours), ("B", "#111", light), ("C", "#222", ours)])
    assert [r.split("</td><td>")[1] for r in row_of(many, "B")] == ["LightEMMA"]
    assert [r.split("</td><td>")[1] for r in row_of(many, "C")] == ["ST-P3"]
    pairs = pairs_markdown(light)
    assert "parsed: 6 of 6 pairs, 3 s ahead" in pairs and pairs.count("\n| ") == 7  # head and 6 pairs


def test_the_comparison_rows_are_in_the_shown_run_s_convention(light, ours):
    html = differences_html(light, [Compared("B", (255, 0, 0), "openemma run", ours)])
    assert "LightEMMA convention, the shown run's" in html
    shown, other = run_scores(light), run_scores(ours, "lightemma")
    shown_row, b_row = row_of(html, "shown")[0], row_of(html, "B")[0]
    assert all(f"<td>{format_m(shown[h])}</td>" in shown_row for h in ("1s", "2s", "3s"))
    assert "parsed: 6 of 6 pairs" in shown_row and "parsed: 10 of 10 pairs" in b_row
    for h in ("1s", "2s", "3s"):
        assert format_m(other[h] - shown[h], signed=True) in b_row
    back = differences_html(ours, [Compared("B", (255, 0, 0), "lightemma run", light)])
    assert "ST-P3 convention" in back
    assert format_m(run_scores(light, "stp3")["3s"] - ours.l2["3s"], signed=True) in row_of(back, "B")[0]


def test_the_strip_labels_lists_and_caption_follow_the_run_s_convention(light, ours):
    own = run_scores(light)
    assert cell_of(light).l2_3s_m == pytest.approx(own["3s"]) and cell_of(ours).l2_3s_m == pytest.approx(ours.l2["3s"])
    assert l2_avg_text(light) == f"L2 {format_m(own['avg'])} m (LightEMMA)"
    assert l2_avg_text(ours) == f"L2 {format_m(ours.l2['avg'])} m"
    assert Run(3, light, "inspector").label.endswith(f"· L2 {format_m(own['avg'])} m (LightEMMA)")
    assert f"L2 {format_m(own['avg'])} m (LightEMMA)" in results_file_panel.row_label(Run(4, light, "x"), 8)
    assert f"L2 {format_m(own['avg'])} m (LightEMMA)" in imported_panel.frame_label(light)
    assert imported_panel.model_conventions(light)[:3] == ("lightemma", "stp3", "uniad")
    assert "parsed: 6 of 6 pairs" in imported_panel.status_html(light, "#123")
    assert l2_text(light).startswith(f"L2 (LightEMMA)  1 s {format_m(own['1s'])} m")
    assert l2_text(ours).startswith(f"L2 (ST-P3)  1 s {format_m(ours.l2['1s'])} m")


def test_a_short_answer_is_counted_against_six(ds, chat):
    rec = plan_lightemma(ds, chat, LIGHT_PAIRS[:4])
    assert rec.status == "partial" and parse_text(rec) == "partial answer: 4 of 6 pairs"
    assert "partial answer: 4 of 6 pairs" in ResultsPanel._header(rec)
    assert cell_of(rec).state == "short"  # 2 s of plan: no L2 at 3 s in its convention


def test_a_record_from_a_file_without_stored_scores_is_scored_from_its_pairs(light):
    """A results line that holds the pairs and the ground truth only (as older files do)."""
    rec = RunRecord.from_json({"sample_token": "t", "scene_name": "s", "backbone": "gpt-4o", "method": "lightemma",
                               "prompt_hash": "abc", "status": "complete", "pairs": light.pairs,
                               "trajectory_xy": light.trajectory_xy, "gt_future_xy": light.gt_future_xy,
                               "n_future": METHOD_SPECS["lightemma"].n_future, "convention": "lightemma"})
    assert rec.l2 == {} and rec.l2_by_convention == {}
    assert run_scores(rec) == score(light.pairs, light.gt_future_xy, "lightemma")
    assert run_scores(rec)["3s"] == pytest.approx(run_scores(light)["3s"])
    assert parse_text(rec) == "parsed: 6 of 6 pairs"
    assert row_of(metrics_html([("prediction", "#000", rec)]), "prediction")[0].split("</td><td>")[1] == "LightEMMA"
