"""openemma-eval report: a static folder that opens from the file system, in Chromium, filters and opens a
frame; what reaches it from results files stays text; real LightEMMA answers make a report of every model."""
import json
from dataclasses import replace

import pytest

from openemma.cli.eval import EvalArgs, ReportArgs, report_main, run as run_eval
from openemma.data import open_dataset
from openemma.evaluation.results_file import RESULTS, ResultsFile, read_records
from openemma.report import build_report
from openemma.report.build import script_data
from openemma.report.summary_html import markdown_html

HOSTILE = '</script><img src=x onerror="document.title=\'pwned\'"><b id=injected>bold</b> & "quotes"'


def _call_argument(text: str, call: str):
    assert text.startswith(call + "(") and text.endswith(");\n")
    return json.loads(text[len(call) + 1:-3])


def test_data_and_summary_are_text_whatever_the_files_hold():
    js = script_data("reportData", {"answer": HOSTILE, "name": "ümlaut\u2028"})
    assert "<" not in js and ">" not in js and "&" not in js and "\u2028" not in js
    assert _call_argument(js, "reportData") == {"answer": HOSTILE, "name": "ümlaut\u2028"}
    page = markdown_html(f"### {HOSTILE}\n\n| a | b |\n|---|---|\n| {HOSTILE.replace('|', '/')} | `x<y` |\n\n- `<i>`\n")
    assert "<img" not in page and "<b " not in page and "<script" not in page.replace("</script", "")
    assert "&lt;/script&gt;" in page and "<code>x&lt;y</code>" in page and "<li><code>&lt;i&gt;</code></li>" in page


@pytest.fixture(scope="module")
def demo_results(demo_root, tmp_path_factory):
    """The kinematic baseline on scene-0001 with a hostile stage-1 answer at its first keyframe."""
    out = tmp_path_factory.mktemp("report-eval")
    run_eval(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), progress=False))
    records, _ = read_records(out / RESULTS)
    first = records[0]
    stages = dict(first.stages)
    stages["scene_description"] = replace(stages["scene_description"], output=HOSTILE)
    (out / RESULTS).unlink()
    results = ResultsFile(out / RESULTS)
    results.write(replace(first, stages=stages))
    for r in records[1:]:
        results.write(r)
    results.close()
    return out, records


@pytest.mark.browser  # launches Chromium itself: no fixture names it
def test_a_report_of_the_demo_opens_from_the_file_system(demo_root, demo_results, tmp_path, capsys):
    from playwright.sync_api import sync_playwright

    from tests.browser import launch_chromium
    results, records = demo_results
    report_main(ReportArgs(paths=(results,), out=tmp_path / "report", dataroot=demo_root))
    assert capsys.readouterr().out.startswith(
        f"wrote {tmp_path / 'report' / 'index.html'}: {len(records)} frames of 1 model, {len(records)} camera images")
    with sync_playwright() as p:
        chromium = launch_chromium(p)
        try:
            page = chromium.new_page(viewport={"width": 1400, "height": 900})
            errors, requests = [], []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto((tmp_path / "report" / "index.html").as_uri())
            page.locator("#frames tbody tr").first.wait_for()
            assert page.locator("details.summary table").first.locator("td", has_text="kinematic").count() >= 1
            assert page.text_content("#count") == f"{len(records)} of {len(records)} frames"
            page.select_option("#scene", "scene-0001")
            page.select_option("#status", "unparsed")
            assert page.text_content("#count") == f"0 of {len(records)} frames"
            page.select_option("#status", "")
            # the frame with the hostile answer, opened from the list
            hostile = next(i for i, text in enumerate(page.locator("#frames tbody tr td:nth-child(2)").all_text_contents())
                           if text.endswith(f"({records[0].sample_token[:8]})"))
            page.locator("#frames tbody tr").nth(hostile).click()
            page.locator("#reasoning pre").first.wait_for()
            assert page.locator("#reasoning pre").first.text_content() == HOSTILE
            assert page.evaluate("document.querySelector('#view img').naturalWidth") == 800
            assert page.locator("#injected").count() == 0 and page.title() != "pwned"
            assert page.evaluate("document.querySelector('#plot').getContext('2d')"
                                 ".getImageData(0, 0, 420, 420).data.some((v, i) => i % 4 === 1 && v > 150 && v < 220)")
            assert errors == []
            assert all(url.startswith("file://") for url in requests)  # nothing from the network
        finally:
            chromium.close()


def test_real_lightemma_answers_make_a_report_of_every_model_worst_frames_first(lightemma_sample, tmp_path):
    """Three scenes of each shared run (conftest): the same wiring as all 3 x 3908 frames, whose report's size and
    build time benchmarks/report_bench.py measures."""
    stats = build_report([lightemma_sample.folder], tmp_path / "report", title="LightEMMA")
    n_frames = {n for _, n, _ in lightemma_sample.counts.values()}
    assert n_frames == {stats.n_frames} and (stats.n_runs, stats.n_images) == (3, 0)  # the models share frames
    data = _call_argument((tmp_path / "report" / "data" / "frames.js").read_text(), "reportData")
    assert [m["name"].split(" · ")[0] for m in data["models"]] == ["gpt-4o", "llama-3.2-11b", "qwen2.5-7b"]
    frames = data["frames"]
    worst = [sum(r["l2"][2] is None or r["f"] for r in f["r"].values()) for f in frames]
    assert worst == sorted(worst, reverse=True) and worst[0] >= 1  # unparsed or failed by most models first
    scene = frames[0]
    texts = _call_argument((tmp_path / "report" / "data" / "text" / f"{scene['x']}.js").read_text(), "reportText")
    assert texts[0] == scene["s"] and set(texts[1][scene["t"]]) == set(scene["r"])


def test_a_report_refuses_to_empty_a_folder_that_is_not_one(demo_results, tmp_path):
    results, _ = demo_results
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("keep me")
    with pytest.raises(ValueError, match="not empty and not a report"):
        build_report([results], tmp_path / "mine")
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "keep me"
    build_report([results], tmp_path / "again")
    build_report([results], tmp_path / "again")  # an earlier report is replaced
    assert open_dataset  # the dataset is optional: plots and text only
