"""A dataroot and a results file written by an attacker, opened in the real inspector in Chromium: the
scene description, a category name and every field of a forged results line are shown as text, never
run (issue #23, items 4 and 5; tests/test_record_fields.py checks the same texts without a browser)."""
from __future__ import annotations

import json
import shutil
import time

import pytest

from .browser import open_page, serve_inspector, wait_until

pytest.importorskip("playwright")

DESCRIPTION = ('<iframe srcdoc="<script>parent.window.__pwned = 1</script>"></iframe>'
               '<img src=x onerror="window.__pwned = 2"> described in the dataroot')
CATEGORY = 'vehicle.car<img src=x onerror="window.__pwned = 3">'
FORGED = {"retries": '<img src=x onerror="window.__pwned = 4">', "seconds": "abc", "message": 12,
          "status": '<img src=x onerror="window.__pwned = 5">', "pairs": [[1.0, "<b>x</b>"]],
          "l2": {"avg": "<img src=x onerror='window.__pwned = 6'>"},
          "intent": '<img src=x onerror="window.__pwned = 7"> forged intent',
          "stages": {"trajectory": {"prompt": "p", "output": "forged answer <img src=x onerror=\"window.__pwned = 8\">",
                                    "seconds": "<img src=x onerror='window.__pwned = 9'>"}}}
UPLOAD_NAME = '<img src=x onerror="window.__pwned = 10">.jsonl'


@pytest.fixture(scope="module")
def hostile_root(demo_root, tmp_path_factory):
    """The demo dataroot with its tables copied and edited (images, sweeps and maps linked, not copied)."""
    root = tmp_path_factory.mktemp("hostile-root")
    for name in ("samples", "sweeps", "maps"):
        (root / name).symlink_to(demo_root / name, target_is_directory=True)
    shutil.copytree(demo_root / "v1.0-mini", root / "v1.0-mini")
    for table, edit in (("scene.json", lambda rows: rows[0].update(description=DESCRIPTION)),
                        ("category.json", lambda rows: next(r for r in rows if r["name"] == "vehicle.car")
                         .update(name=CATEGORY))):
        path = root / "v1.0-mini" / table
        rows = json.loads(path.read_text())
        edit(rows)
        path.write_text(json.dumps(rows))
    return root


@pytest.fixture(scope="module")
def app(hostile_root, tmp_path_factory):
    yield from serve_inspector(dataroot=hostile_root, cache_dir=tmp_path_factory.mktemp("untrusted-cache"))


def assert_nothing_injected(page) -> None:
    time.sleep(2.0)  # time for any script to run
    assert page.evaluate("window.__pwned") is None
    assert page.locator("iframe[srcdoc]").count() == 0 and page.locator("img[src='x']").count() == 0
    assert page.locator("img[src*='127.0.0.1:9']").count() == 0


def test_dataroot_text_and_a_forged_results_file_are_shown_as_text(app, browser):
    page, s = open_page(app, browser)
    try:
        described = page.get_by_text("described in the dataroot").first
        described.wait_for(timeout=30_000)
        assert DESCRIPTION in described.inner_text()  # the description, as the text it is

        boxes = [b for b in s.layers.shown_gt_boxes if b.category == CATEGORY]
        assert boxes, "the keyframe shows a box of the renamed category"
        s.select_box(boxes[0].center, [0.0, 0.0, -1.0])  # a click inside it: before any detection over it
        page.get_by_text(CATEGORY).first.wait_for(timeout=30_000)
        assert_nothing_injected(page)

        token = s.view.frame.sample_token
        line = {"sample_token": token, "scene_name": s.view.frame.scene_name, "backbone": "forged",
                "method": "openemma", "prompt_hash": s.prompt_panel.prompts.hash, "settings": {}, **FORGED}
        s.open_results_upload(UPLOAD_NAME, (json.dumps(line) + "\n").encode())
        run = next(r for r in s.history(token) if r.source == UPLOAD_NAME)
        assert len(run.record.invalid_fields) == 7  # retries, seconds, message, status, pairs, l2, a stage's seconds
        s.jump_to_run(run)
        wait_until(lambda: s.shown is run, what="the forged run on screen")
        page.get_by_text("forged answer <img").first.wait_for(timeout=30_000)
        page.get_by_text("forged intent").first.wait_for(timeout=30_000)
        page.get_by_role("tab", name="Runs").click()
        page.get_by_text("7 fields of 1 run had the wrong type and were left out").first.wait_for(timeout=30_000)
        page.get_by_text(UPLOAD_NAME).first.wait_for(timeout=30_000)
        assert_nothing_injected(page)
    finally:
        page.close()
