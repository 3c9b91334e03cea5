"""What the reader sees in words and marks: a keyframe with no future to check, counts in the right number,
no count of 0 where nothing was checked, readable distance marks, the ground grid under the road."""
import numpy as np
import viser

from inspector.layers import MAP_CROSSING_Z_M, MAP_DIVIDER_Z_M, MAP_DRIVABLE_Z_M, SceneLayers
from inspector.messages import counted
from inspector.panels.results_panel import Compared, scene_changes_html
from openemma.evaluation.records import RunRecord
from openemma.evaluation.summary import summary_markdown, summary_rows
from openemma.render.bev import AXIS_LABEL_RGB, BevWindow, render_bev
from openemma.render.composition import safety_text
from tests.browser import free_port

GT = [[5.0 * (i + 1), 0.0] for i in range(10)]


def _record(token: str = "t0", **extra) -> RunRecord:
    return RunRecord.from_json({"sample_token": token, "scene_name": "scene-0001", "backbone": "m",
                                "method": "openemma", "prompt_hash": "p0", "settings": {}, "status": "complete",
                                "pairs": [[10.0, 0.0]] * 10, "gt_future_xy": GT, **extra})


def test_a_keyframe_with_no_future_says_there_is_nothing_to_check():
    nothing = {"steps": [], "first_step": None, "gt_steps": [], "gt_first_step": None}
    text = safety_text(_record(collision=nothing, off_road=nothing))
    assert text == ("Collision: – (this keyframe has no future keyframe to check against). "
                    "Off-road: – (no future keyframe to check).")
    assert "0.0 s" not in text
    some = {"steps": [False] * 4, "first_step": None, "gt_steps": [], "gt_first_step": None}
    assert safety_text(_record(collision=some)).startswith(
        "Collision: none within 2.0 s; ground truth – (no future to check).")


def test_counts_take_the_noun_in_the_right_number():
    assert [counted(n, "keyframe") for n in (0, 1, 2, 1234)] == ["0 keyframes", "1 keyframe", "2 keyframes",
                                                                "1,234 keyframes"]
    compared = Compared("B", (255, 0, 0), "variant B", None)
    assert "B</span> on 1 keyframe:" in scene_changes_html([(compared, [(3, 1.0, 0.5)])])
    assert "on 2 keyframes:" in scene_changes_html([(compared, [(3, 1.0, 0.5), (4, 1.0, 2.0)])])


def test_the_safety_table_shows_a_dash_not_0_where_nothing_was_checked():
    md = summary_markdown(summary_rows([_record()]))
    line = next(line for line in md.splitlines() if line.startswith("| openemma | m |") and line.count("|") == 14)
    assert line.endswith("| 0 | – | – |")  # checked 0, ground truth collides –, off-road –
    hit = {"steps": [False] * 10, "first_step": None, "gt_steps": [False] * 10, "gt_first_step": None}
    md = summary_markdown(summary_rows([_record(collision=hit)]))
    line = next(line for line in md.splitlines() if line.startswith("| openemma | m |") and line.count("|") == 14)
    assert line.endswith("| 1 | 0 | – |")


def test_the_distance_marks_of_the_birds_eye_panel_are_light_on_the_dark_ground():
    window = BevWindow()
    img = render_bev(None, window=window)
    u, v = np.round(window.to_px([[20.0, window.half_width_m - 0.5]])[0]).astype(int)
    mark = img[max(0, v - 14):v + 2, u:u + 40]
    assert mark.max() >= min(AXIS_LABEL_RGB) - 10  # the "20 m" text, not dark grey
    assert min(AXIS_LABEL_RGB) > 200


def test_the_ground_grid_lies_under_the_map():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        layers = SceneLayers(server.scene)
        assert layers.grid.position[2] < min(MAP_DRIVABLE_Z_M, MAP_CROSSING_Z_M, MAP_DIVIDER_Z_M)
    finally:
        server.stop()
