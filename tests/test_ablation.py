"""Input ablations (issue 27 items 1 and 2): RunSettings' identity, the --ablate flag, the images and prompt
text each ablation sends (on the demo and on the fake chat server), and the reliance figures of `compare`
on hand-built records."""
from __future__ import annotations

import base64
import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from openemma.backbones import load_backbone
from openemma.cli.eval import EvalArgs, main, run
from openemma.data import open_dataset
from openemma.evaluation.compare import NOT_RERUN, ablation_rows, compare_all, load_runs
from openemma.evaluation.records import RunRecord, dumps
from openemma.evaluation.results_file import RESULTS
from openemma.metrics import score
from openemma.planner import Planner
from openemma.planner.images import ABLATION_GREY, other_scene_keyframe
from openemma.planner.settings import RunSettings, parse_ablation_flags
from openemma.planner.values import NO_HISTORY_TEXT, ablated_motion

from .chat_server import user_text

KEY_ENV = "OPENEMMA_TEST_API_KEY"


# --- identity and flags (no data) -------------------------------------------------------------------
def test_ablations_are_part_of_the_identity_only_when_set_and_round_trip():
    assert RunSettings().identity() == {} and not RunSettings().ablated
    s = RunSettings(n_images=3, image_ablation="other-scene", history_ablation="no-history")
    assert s.identity() == {"n_images": 3, "ablate_image": "other-scene", "ablate_history": "no-history"} and s.ablated
    assert RunSettings.from_identity(s.identity()) == s
    assert RunSettings.from_identity(json.loads(json.dumps(RunSettings(history_ablation="constant").identity()))) \
        == RunSettings(history_ablation="constant")
    with pytest.raises(ValueError, match="image_ablation must be one of none, blank, noise, other-scene"):
        RunSettings(image_ablation="sky")
    with pytest.raises(ValueError, match="history_ablation must be one of"):
        RunSettings.from_identity({"ablate_history": "none-at-all"})


def test_the_ablate_flag_takes_the_issues_words_and_refuses_anything_else(tmp_path, capsys):
    assert parse_ablation_flags(["image=blank", "history=constant"]) == {"image_ablation": "blank",
                                                                         "history_ablation": "constant"}
    assert parse_ablation_flags(["history=none"]) == {"history_ablation": "no-history"}  # none: no history sent
    assert parse_ablation_flags(["image=other-scene"]) == {"image_ablation": "other-scene"}
    for bad in ("image=sky", "image", "camera=blank", "image=none"):
        with pytest.raises(ValueError, match="give KIND=VALUE, one of image=blank|noise|other-scene"):
            parse_ablation_flags([bad])
    with pytest.raises(ValueError, match="given twice"):
        parse_ablation_flags(["image=blank", "image=noise"])
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(out), "--ablate", "image=blank", "--ablate", "history=sometimes"])
    assert exc.value.code == 2 and "history=none|no-history|constant" in capsys.readouterr().err
    assert not out.exists()  # refused before the folder was taken


# --- reliance on hand-built records ------------------------------------------------------------------
GT = [[5.0 * (i + 1), 0.0] for i in range(10)]  # 10 m/s straight: 30 m at 3 s


def _record(token: str, backbone: str, speed: float | None, settings: dict, pdms: float | None = None,
            n_images: int = 1) -> RunRecord:
    """A frame planned at a constant `speed` straight ahead (None: nothing parsed)."""
    traj = [] if speed is None else [[speed * 0.5 * (i + 1), 0.0] for i in range(10)]
    return RunRecord.from_json({
        "sample_token": token, "scene_name": "scene-0001", "backbone": backbone, "method": "openemma",
        "prompt_hash": "p0", "settings": settings, "status": "none" if speed is None else "complete",
        "pairs": [] if speed is None else [[speed, 0.0]] * 10, "trajectory_xy": traj, "gt_future_xy": GT,
        "past_speed_mps": [9.0, 9.0], "past_curvature_per_m": [0.0, 0.0], "n_images": n_images,
        "stages": {"trajectory": {"prompt": "", "output": f"Final answer: {speed}", "seconds": 0.0}},
        "pdm": {} if pdms is None else {"pdms": pdms}})


@pytest.fixture
def ablation_folder(tmp_path) -> Path:
    """A VLM's plain run at 9 m/s (3 m short at 3 s), its image=blank run (8 m/s on t0 and t1), its
    history=no-history run (6 m/s everywhere), and a kinematic run sent no image, with its history ablation."""
    t = [f"t{i}" for i in range(4)]
    records = ([_record(x, "vlm", 9.0, {}, pdms=0.9) for x in t]
               + [_record(x, "vlm", s, {"ablate_image": "blank"}, pdms=p)
                  for x, s, p in zip(t, (8.0, 8.0, 9.0, 9.0), (0.6, 0.6, 0.9, None))]
               + [_record(x, "vlm", 6.0, {"ablate_history": "no-history"}) for x in t]
               + [_record(x, "kinematic", 9.0, {}, n_images=0) for x in t]
               + [_record(x, "kinematic", None, {"ablate_history": "no-history"}, n_images=0) for x in t])
    folder = tmp_path / "runs"
    folder.mkdir()
    (folder / RESULTS).write_text("".join(dumps(r) + "\n" for r in records))
    return folder


def test_reliance_is_the_plan_change_at_3s_over_the_plain_runs_l2_at_3s(ablation_folder):
    rows = {(r.model.split(" · ")[0], r.ablation): r for r in ablation_rows(load_runs([ablation_folder]))}
    assert set(rows) == {("vlm", "image=blank"), ("vlm", "history=no-history"),
                         ("kinematic", "history=no-history"), ("kinematic", "image (any)")}
    image = rows["vlm", "image=blank"]
    assert (image.n_paired, image.n_changed, image.n_answer_changed) == (4, 2, 2) and image.changed_share == 0.5
    assert image.plan_change_3s_m == pytest.approx(1.5) and image.plain_l2_3s_m == pytest.approx(3.0)
    assert image.reliance == pytest.approx(0.5) and image.kind == "image"
    assert image.pdms_change == pytest.approx(-0.2) and image.n_pdms == 3  # t3's ablated record has no PDMS
    plain, slower = score([[9.0, 0.0]] * 10, GT, "stp3"), score([[8.0, 0.0]] * 10, GT, "stp3")
    assert image.l2_avg_change_m == pytest.approx((slower["avg"] - plain["avg"]) / 2)
    assert image.l2_3s_change_m == pytest.approx((slower["3s"] - plain["3s"]) / 2)
    history = rows["vlm", "history=no-history"]
    assert history.reliance == pytest.approx(9.0 / 3.0) and history.changed_share == 1.0 and history.kind == "history"
    kin = rows["kinematic", "history=no-history"]  # nothing parsed without history: changed, no reliance
    assert kin.changed_share == 1.0 and kin.reliance is None and kin.n_reliance == 0
    assert rows["kinematic", "image (any)"].note == NOT_RERUN and rows["kinematic", "image (any)"].reliance == 0.0


def test_compare_prints_the_ablations_with_each_reliance_in_its_column(ablation_folder, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compare", str(ablation_folder), "--baseline", "none"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    lines = {line.split(" | ")[1]: line for line in out.splitlines() if line.startswith("| vlm · openemma |")
             and "=" in line.split(" | ")[1]}
    image = [c.strip() for c in lines["image=blank"].split("|")]
    assert image[3:5] == ["4", "50.0%"] and image[11:13] == ["0.50", ""]
    history = [c.strip() for c in lines["history=no-history"].split("|")]
    assert history[11:13] == ["", "3.00"]
    assert f"0.00 ({NOT_RERUN})" in out and "Reliance: the mean distance between the plain plan" in out


def test_no_ablations_no_section(ablation_folder):
    runs = [r for r in load_runs([ablation_folder]) if "ablate" not in r.name]
    assert ablation_rows(runs) == [] and "Ablations" not in compare_all(runs).markdown()


# --- what each ablation sends, on the demo ------------------------------------------------------------
@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    return ds, ds.sample_tokens("scene-0001")[12]


def test_image_ablations_replace_the_current_and_history_images_as_named(demo):
    ds, token = demo
    true = ds.frame(token)
    item, _ = RunSettings(n_images=3, image_ablation="blank").plan_item(ds, token, uses_images=True)
    assert item.frame is not true and [b.token for b in item.frame.gt_boxes] == [b.token for b in true.gt_boxes]
    assert item.frame.sample_token == token
    assert item.frame.image_rgb.shape == true.image_rgb.shape and len(item.history_images) == 2
    assert all(np.all(im == ABLATION_GREY) for im in [item.frame.image_rgb, *item.history_images])
    assert not np.all(true.image_rgb == ABLATION_GREY)  # the keyframe's own frame is untouched
    noise, _ = RunSettings(n_images=3, image_ablation="noise").plan_item(ds, token, uses_images=True)
    again, _ = RunSettings(n_images=3, image_ablation="noise").plan_item(ds, token, uses_images=True)
    images = [noise.frame.image_rgb, *noise.history_images]
    assert all(np.array_equal(a, b) for a, b in zip(images, [again.frame.image_rgb, *again.history_images]))
    assert not np.array_equal(images[0], images[1]) and abs(float(images[0].mean()) - 127.5) < 1.0
    other_token = ds.sample_tokens("scene-0002")[12]
    other_noise, _ = RunSettings(image_ablation="noise").plan_item(ds, other_token, uses_images=True)
    assert not np.array_equal(other_noise.frame.image_rgb, images[0])  # seeded by the token
    swapped, _ = RunSettings(n_images=3, image_ablation="other-scene").plan_item(ds, token, uses_images=True)
    stand_in = other_scene_keyframe(ds, token, 3)
    assert ds.scene_of(stand_in) != "scene-0001" and stand_in == other_scene_keyframe(ds, token, 3)
    assert np.array_equal(swapped.frame.image_rgb, ds.frame(stand_in).image_rgb)
    assert all(np.array_equal(a, b) for a, b in zip(swapped.history_images, ds.history_images(stand_in, 3)))
    plain, _ = RunSettings(image_ablation="blank").plan_item(ds, token, uses_images=False)
    assert plain.frame.sample_token == token and plain.history_images == []  # no image read for it


def test_history_ablations_send_no_history_or_the_current_step_repeated(demo):
    ds, token = demo
    motion = ds.ego_motion(token)
    backbone = load_backbone()  # kinematic: it plans from the history the request carries
    plain = Planner(backbone).plan(ds.frame(token), motion)
    item, _ = RunSettings(history_ablation="constant").plan_item(ds, token, uses_images=False)
    np.testing.assert_array_equal(item.motion.future_xy, motion.future_xy)  # scored as the plain run
    constant = Planner(backbone).plan(item.frame, item.motion)
    repeated = "[" + ", ".join([f"[{motion.speed_mps:.2f}, {motion.curvature_per_m:.4f}]"] * motion.n_past) + "]"
    assert repeated in constant.stages["trajectory"].prompt and constant.pairs == plain.pairs
    item, _ = RunSettings(history_ablation="no-history").plan_item(ds, token, uses_images=False)
    none = Planner(backbone).plan(item.frame, item.motion)
    prompt = none.stages["trajectory"].prompt
    assert NO_HISTORY_TEXT in prompt and "first keyframe" not in prompt and f"{motion.speed_mps:.2f}," not in prompt
    assert none.pairs == [(0.0, 0.0)] * 10 and item.motion.speed_mps == motion.speed_mps
    assert ablated_motion(motion, "none") is motion


def _api(server, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "sk-test-ablation")
    return load_backbone("openai-compatible", model="m", base_url=server.url, api_key_env=KEY_ENV, backoff_s=0.01)


def _images_sent(body: dict) -> list[np.ndarray]:
    urls = [c["image_url"]["url"] for c in body["messages"][-1]["content"] if c["type"] == "image_url"]
    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(u.split(",", 1)[1]))).convert("RGB")) for u in urls]


def test_the_server_gets_the_ablated_images_and_history(demo, chat_server, monkeypatch):
    ds, token = demo
    motion = ds.ego_motion(token)
    settings = RunSettings(n_images=2, image_ablation="blank", history_ablation="constant")
    item, _ = settings.plan_item(ds, token, uses_images=True)
    Planner(_api(chat_server, monkeypatch), method="zero-shot", **settings.planner_options()).plan_batch([item])
    (request,) = [q["body"] for q in chat_server.requests]
    images = _images_sent(request)
    assert len(images) == 2 and all(np.abs(im.astype(int) - ABLATION_GREY).max() <= 2 for im in images)
    repeated = "[" + ", ".join([f"[{motion.speed_mps:.2f}, {motion.curvature_per_m:.4f}]"] * motion.n_past) + "]"
    assert repeated in user_text(request)
    chat_server.requests.clear()
    item, _ = RunSettings(image_ablation="other-scene", history_ablation="no-history").plan_item(ds, token, True)
    Planner(_api(chat_server, monkeypatch), method="zero-shot").plan_batch([item])
    (request,) = [q["body"] for q in chat_server.requests]
    (sent,) = _images_sent(request)
    stand_in = ds.frame(other_scene_keyframe(ds, token)).image_rgb.astype(int)
    own = ds.frame(token).image_rgb.astype(int)
    assert np.abs(sent - stand_in).mean() < 3 < np.abs(sent - own).mean()
    assert NO_HISTORY_TEXT in user_text(request) and "first keyframe" not in user_text(request)


def test_eval_runs_the_history_ablation_and_skips_the_image_one_for_a_backbone_without_images(demo_root, tmp_path,
                                                                                               capsys):
    out = tmp_path / "kin"
    base = dict(out=out, dataroot=demo_root, limit=2, progress=False, collision="none", baseline="none")
    assert run(EvalArgs(**base, ablate=("image=blank",))) == 0
    assert "kinematic reads no image" in capsys.readouterr().out and not (out / RESULTS).exists()
    assert run(EvalArgs(**base, ablate=("image=noise", "history=none"))) == 0
    lines = [json.loads(line) for line in (out / RESULTS).read_text().splitlines()]
    assert [line["settings"] for line in lines] == [{"ablate_history": "no-history"}] * 2
    assert all(NO_HISTORY_TEXT in line["stages"]["trajectory"]["prompt"] for line in lines)


def test_the_inputs_panel_offers_every_ablation_and_puts_it_in_the_runs_settings():
    import contextlib

    import viser

    from inspector.panels.inputs_panel import HISTORY_ABLATION_LABELS, IMAGE_ABLATION_LABELS, InputsPanel
    from openemma.planner.settings import IMAGE_ABLATIONS
    from openemma.planner.values import HISTORY_ABLATIONS
    assert tuple(IMAGE_ABLATION_LABELS.values()) == IMAGE_ABLATIONS
    assert tuple(HISTORY_ABLATION_LABELS.values()) == HISTORY_ABLATIONS
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = InputsPanel(server.gui, lambda: None, "")
        assert panel.run_settings().identity() == {}
        assert tuple(panel.image_ablation.options) == tuple(IMAGE_ABLATION_LABELS)
        panel.show_variant_choices(RunSettings(image_ablation="other-scene", history_ablation="constant"))
        assert panel.run_settings().identity() == {"ablate_image": "other-scene", "ablate_history": "constant"}
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
