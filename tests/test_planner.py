"""The planner end to end: kinematic default, the four tiny real models, an OpenAI-compatible server,
batching of stage 1, retries, stage 2 alone, zero-shot, cancel."""
import json
import re
import threading

import numpy as np
import pytest

from openemma.backbones import Cancelled, Generation, load_backbone
from openemma.backbones.kinematic import KinematicBackbone
from openemma.data import Box3D, open_dataset
from openemma.kinematics import integrate
from openemma.parsing import MAX_OUTPUT_CHARS, STATUSES
from openemma.planner import PlanItem, Planner, StageOutput
from openemma.evaluation.records import dumps, plan_record
from openemma.prompts import STAGE1_KEYS, PromptSet

from .chat_server import user_text
from .dataroots import write_motion_dataroot
from .plan_frames import CURVS, SPEEDS, write_planning_dataroot
from .plan_frames import at_keyframe as _at
from .tiny_vlms import build_tiny_vlm

KEY_ENV = "OPENEMMA_TEST_API_KEY"
ANSWER = "Final answer: [" + ", ".join(f"[{6 + 0.2 * i:.1f}, 0.01]" for i in range(10)) + "]"


class RecordingKinematic(KinematicBackbone):
    """The real kinematic backbone, remembering what each generate call was asked."""

    def __init__(self):
        super().__init__()
        self.calls = []

    def generate(self, requests, cancel=None):
        self.calls.append([r.context["stage"] for r in requests])
        return super().generate(requests, cancel)


def test_kinematic_plan_continues_the_last_step(ds):
    frame, motion = _at(ds, 12)
    r = Planner(load_backbone()).plan(frame, motion)
    assert r.status == "complete" and r.retries == 0 and r.backbone == "kinematic" and r.method == "openemma"
    assert list(r.stages) == [*STAGE1_KEYS, "trajectory"]
    v, k = SPEEDS[11], CURVS[11]
    assert r.pairs == [(pytest.approx(v), pytest.approx(k))] * 10
    np.testing.assert_allclose(r.trajectory_xy, integrate([v] * 10, [k] * 10, 0.5), atol=1e-3)
    history = "[" + ", ".join(f"[{s:.2f}, {c:.4f}]" for s, c in zip(SPEEDS[2:12], CURVS[2:12])) + "]"
    assert history in r.stages["trajectory"].prompt and history in r.stages["driving_intent"].prompt
    assert r.stages["trajectory"].system == PromptSet.default().prompts["system"]
    assert r.intent == r.stages["driving_intent"].output and f"{v:.2f} m/s" in r.intent
    assert r.prompt_hash == PromptSet.default().hash
    assert json.loads(dumps(plan_record(frame.sample_token, "s", motion, r)))["stages"]["trajectory"]["status"] == \
        "complete"


def test_kinematic_never_decodes_the_image(tmp_path):
    write_motion_dataroot(tmp_path, SPEEDS[:6], CURVS[:6])  # no image files at all
    ds = open_dataset(tmp_path)
    frame, motion = _at(ds, 3)
    r = Planner(load_backbone()).plan(frame, motion)
    assert r.status == "complete" and "image_rgb" not in vars(frame)
    first = Planner(load_backbone()).plan(*_at(ds, 0))
    assert "not available (this is the first keyframe" in first.stages["trajectory"].prompt
    assert first.pairs == [(0.0, 0.0)] * 10 and np.allclose(first.trajectory_xy, 0)


def test_stage1_is_one_batched_generate(ds):
    frame, motion = _at(ds, 12)
    for options, calls in [({}, [list(STAGE1_KEYS), ["trajectory"]]),
                           ({"batch_stage1": False}, [[s] for s in STAGE1_KEYS] + [["trajectory"]]),
                           ({"method": "zero-shot"}, [["trajectory"]])]:
        bb = RecordingKinematic()
        Planner(bb, **options).plan(frame, motion)
        assert bb.calls == calls, options


def test_each_tiny_model_through_the_whole_planner(ds, tiny_vlm):
    frame, motion = _at(ds, 12)
    bb = load_backbone("transformers", model=str(tiny_vlm), max_new_tokens=8, generate_kwargs={"min_new_tokens": 8})
    stages_seen = []
    r = Planner(bb, retries=1).plan(frame, motion, prev_intent="Keep the lane at 7 m/s.",
                                    on_stage=lambda name, out: stages_seen.append(name))
    assert stages_seen == [*STAGE1_KEYS, "trajectory"] and r.backbone == str(tiny_vlm)
    for name, out in r.stages.items():
        assert out.prompt_tokens > 50 and out.completion_tokens == 8 and out.seconds > 0, name
    assert "Half a second ago your intent was: Keep the lane at 7 m/s." in r.stages["driving_intent"].prompt
    for key in STAGE1_KEYS:  # stage 2 saw what stage 1 said
        assert r.stages[key].output.strip() in r.stages["trajectory"].prompt
    # 8 tokens cannot hold ten pairs (the byte-level pre-tokenizer gives every number its own tokens), so
    # the first answer is never complete and the one retry always happens
    assert r.status in STATUSES and r.status != "complete" and len(r.trajectory_xy) == len(r.pairs)
    assert r.retries == 1 and len(r.attempts) == 2 and all(a.status != "complete" for a in r.attempts)
    assert r.attempts[1].completion_tokens == 8 and any(a is r.stages["trajectory"] for a in r.attempts)
    assert r.intent == r.stages["driving_intent"].output.strip()
    sequential = Planner(bb, retries=0, batch_stage1=False).run_stage1(frame, motion, "Keep the lane at 7 m/s.")
    assert {k: s.output for k, s in sequential.items()} == {k: r.stages[k].output for k in STAGE1_KEYS}
    bb.close()


def test_the_real_nuscenes_keyframe(real_sample_root, tiny_vlm_root):
    ds = open_dataset(real_sample_root)
    frame, motion = _at_real(ds)
    bb = load_backbone("transformers", model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)), max_new_tokens=4)
    r = Planner(bb, retries=0).plan(frame, motion)
    assert frame.image_rgb.shape == (900, 1600, 3) and r.stages["scene_description"].prompt_tokens > 50
    assert "first keyframe of the scene" in r.stages["trajectory"].prompt
    k = Planner(load_backbone()).plan(frame, motion)
    assert k.status == "complete" and k.pairs == [(0.0, 0.0)] * 10


def _at_real(ds):
    (scene,) = ds.scenes()
    token = ds.sample_tokens(scene.name)[0]
    return ds.frame(token), ds.ego_motion(token)


def _api(server, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "sk-test-planner")
    return load_backbone("openai-compatible", model="m", base_url=server.url, api_key_env=KEY_ENV, backoff_s=0.01)


def _stage_of(body):
    text = user_text(body)
    return "trajectory" if "Final answer:" in text else "stage1"


def test_retries_only_until_the_answer_parses(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    replies = iter(["I am not sure what to do.", ANSWER])
    chat_server.reply = lambda body: "A scene." if _stage_of(body) == "stage1" else next(replies)
    r = Planner(_api(chat_server, monkeypatch), retries=3).plan(frame, motion)
    assert r.status == "complete" and r.retries == 1 and [a.status for a in r.attempts] == ["none", "complete"]
    temps = [q["body"]["temperature"] for q in chat_server.requests if _stage_of(q["body"]) == "trajectory"]
    assert temps == [0.0, 0.7]  # a retry samples; greedy would repeat the same unparsable answer
    assert len(chat_server.requests) == 3 + 2 and r.stages["trajectory"] is r.attempts[1]
    assert r.pairs[0] == (6.0, 0.01) and len(r.trajectory_xy) == 10


def test_the_best_try_is_kept_when_none_parses(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    replies = iter(["no idea", "Final answer: [[5.0, 0.0], [5.0, 0.0], [5.0, 0.0]]", "Final answer: [[nan, 0.0]]"])
    chat_server.reply = lambda body: "A scene." if _stage_of(body) == "stage1" else next(replies)
    r = Planner(_api(chat_server, monkeypatch), retries=2).plan(frame, motion)
    assert r.retries == 2 and [a.status for a in r.attempts] == ["none", "partial", "invalid"]
    assert r.status == "partial" and r.trajectory_xy.shape == (3, 2) and r.stages["trajectory"] is r.attempts[1]
    chat_server.reply = lambda body: "nothing useful"
    r = Planner(_api(chat_server, monkeypatch), retries=0, method="zero-shot").plan(frame, motion)
    assert r.status == "none" and r.trajectory_xy.shape == (0, 2) and r.pairs == [] and r.retries == 0


def test_a_restated_history_is_not_taken_as_the_plan(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)

    def echo_then_answer(body):
        history = re.search(r"apart: (\[\[.*?\]\])\n", user_text(body)).group(1)
        return f"You drove {history}. {ANSWER.replace('Final answer: ', 'So I plan ')}"
    chat_server.reply = echo_then_answer
    r = Planner(_api(chat_server, monkeypatch), method="zero-shot").plan(frame, motion)
    assert r.status == "complete" and r.pairs[0] == (6.0, 0.01) and "history" in r.message


def test_stage2_only_with_edited_stage1_texts(ds):
    frame, motion = _at(ds, 12)
    bb = RecordingKinematic()
    edited = {"scene_description": "EDITED: a red light ahead.", "critical_objects": "EDITED: a bus on the left.",
              "driving_intent": "EDITED: stop at the line."}
    r = Planner(bb).plan(frame, motion, stage1=edited)
    assert bb.calls == [["trajectory"]] and r.intent == "EDITED: stop at the line."
    assert all(r.stages[k].edited and r.stages[k].output == edited[k] for k in STAGE1_KEYS)
    assert all(text in r.stages["trajectory"].prompt for text in edited.values())
    with pytest.raises(ValueError, match=r"stage1 texts lack \['driving_intent'\]"):
        Planner(bb).plan(frame, motion, stage1={k: edited[k] for k in STAGE1_KEYS[:2]})
    with pytest.raises(ValueError, match="'zero-shot' has no stage 1"):
        Planner(bb, method="zero-shot").plan(frame, motion, stage1=edited)


def test_zero_shot_sends_one_prompt_without_stage1(ds):
    frame, motion = _at(ds, 12)
    r = Planner(load_backbone(), method="zero-shot").plan(frame, motion)
    assert list(r.stages) == ["trajectory"] and r.intent is None and r.method == "zero-shot"
    assert r.stages["trajectory"].prompt.startswith("Plan the next 5 s of the car")
    assert "First reason in a few sentences from the image" in r.stages["trajectory"].prompt
    assert "Scene:" not in r.stages["trajectory"].prompt


def test_cancel_before_and_between_stages(ds):
    frame, motion = _at(ds, 12)
    bb = RecordingKinematic()
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        Planner(bb).plan(frame, motion, cancel=cancel)
    assert bb.calls == []
    cancel.clear()

    def stop_after_stage1(name, out: StageOutput):
        cancel.set()  # what the inspector's Cancel button does while stage 1 is shown
    with pytest.raises(Cancelled):
        Planner(bb).plan(frame, motion, cancel=cancel, on_stage=stop_after_stage1)
    assert bb.calls == [list(STAGE1_KEYS)]


def test_detections_text_matches_the_boxes(ds):
    frame, motion = _at(ds, 12)
    prompts = PromptSet.default().replace(name="with-boxes", critical_objects="Objects found:\n{detections}")
    ego_v = motion.speed_mps
    boxes = [Box3D(np.array([20.0, -3.5, 0.5]), np.array([1.9, 4.5, 1.6]), 0.0, "vehicle.car",
                   velocity_xy_mps=np.array([ego_v - 4.0, 0.0])),  # 4 m/s slower than us, straight ahead-ish
             Box3D(np.array([8.0, 2.0, 0.5]), np.array([0.6, 0.6, 1.7]), 0.0, "human.pedestrian.adult")]
    r = Planner(load_backbone(), prompts).plan(frame, motion, detections=boxes)
    closing = 4.0 * 20.0 / np.hypot(20.0, 3.5)
    assert r.stages["critical_objects"].prompt == (
        "Objects found:\nObjects detected around the car (nearest first):\n"
        "- pedestrian: 8.2 m away, 14 deg to the left (8.0 m ahead, 2.0 m to the left)\n"
        f"- car: 20.3 m away, 10 deg to the right (20.0 m ahead, 3.5 m to the right), closing in at {closing:.1f} m/s")
    assert r.prompt_hash == prompts.hash != PromptSet.default().hash
    assert Planner(load_backbone(), prompts).plan(frame, motion, detections=[]).stages["critical_objects"].prompt == \
        "Objects found:\nObjects detected around the car: none."
    assert Planner(load_backbone(), prompts).plan(frame, motion).stages["critical_objects"].prompt == "Objects found:"


def test_self_consistency_takes_the_per_step_median_of_known_samples(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    answers = iter([[(5.0, 0.00)] * 10, [(7.0, 0.02)] * 10, "no numbers here", [(6.0, 0.01)] * 9 + [(9.0, 0.03)],
                    [(4.0, -0.01)] * 10])

    def reply(body):
        text = user_text(body)
        if "Final answer:" not in text:  # stage 1
            return "A quiet road."
        a = next(answers)
        return a if isinstance(a, str) else "Final answer: [" + ", ".join(f"[{v}, {k}]" for v, k in a) + "]"

    chat_server.reply = reply
    bb = _api(chat_server, monkeypatch)
    r = Planner(bb, n_samples=5, sample_temperature=0.9, retries=0).plan(frame, motion)
    sent = [q["body"] for q in chat_server.requests if "Final answer:" in user_text(q["body"])]
    assert len(sent) == 5 and all(b["temperature"] == 0.9 for b in sent)
    known = np.array([[(5.0, 0.00)] * 10, [(7.0, 0.02)] * 10, [(6.0, 0.01)] * 9 + [(9.0, 0.03)], [(4.0, -0.01)] * 10])
    np.testing.assert_allclose(r.pairs, np.median(known, axis=0))
    assert r.status == "complete" and len(r.samples) == 4 and "median of 4 of 5" in r.message
    np.testing.assert_allclose(r.spread["speed_mps"], known[:, :, 0].std(axis=0))
    np.testing.assert_allclose(r.trajectory_xy, integrate(*np.median(known, axis=0).T, 0.5))
    assert len(r.samples_xy) == 4 and r.spread["xy_m"][-1] > r.spread["xy_m"][0] > 0


def test_several_images_reach_the_server_in_order(ds, chat_server, monkeypatch):
    tokens = ds.sample_tokens("scene-test")
    frames = [ds.frame(t) for t in tokens[8:13]]
    history = [f.image_rgb for f in frames[:-1]]
    r = Planner(_api(chat_server, monkeypatch), n_images=4).plan(frames[-1], ds.ego_motion(tokens[12]),
                                                                  history_images=history)
    assert r.n_images == 4 and not r.notes
    from PIL import Image
    import base64
    import io
    for q in chat_server.requests:
        parts = q["body"]["messages"][-1]["content"]
        urls = [p["image_url"]["url"] for p in parts if p["type"] == "image_url"]
        assert len(urls) == 4
        got = [np.asarray(Image.open(io.BytesIO(base64.b64decode(u.split(",", 1)[1])))) for u in urls]
        assert max(got[0].shape[:2]) == 640  # long side capped so that ten frames fit
        want = [f.image_rgb for f in frames[1:]]  # the last three past keyframes, then now
        for g, w in zip(got, want):
            small = np.asarray(Image.fromarray(w).resize(g.shape[1::-1]))
            assert np.abs(g.astype(int) - small.astype(int)).mean() < 12  # JPEG noise, same picture
        assert "The 4 images are the front camera" in user_text(q["body"])


def test_a_one_image_backbone_gets_the_current_frame_and_a_note(ds, tiny_vlm_root):
    tokens = ds.sample_tokens("scene-test")
    frame = ds.frame(tokens[12])
    bb = load_backbone("transformers", model=str(build_tiny_vlm("llava_next", tiny_vlm_root)), max_new_tokens=4)
    try:
        r = Planner(bb, n_images=3, retries=0).plan(frame, ds.ego_motion(tokens[12]),
                                                     history_images=[ds.frame(t).image_rgb for t in tokens[10:12]])
    finally:
        bb.close()
    assert r.n_images == 1 and "sent the current frame only instead of 3" in r.notes[0]


def test_bad_planner_options():
    with pytest.raises(ValueError, match=r"unknown method 'few-shot'; choose one of "
                                         r"\('openemma', 'zero-shot', 'lightemma'\)"):
        Planner(load_backbone(), method="few-shot")
    with pytest.raises(ValueError, match="retries must be >= 0"):
        Planner(load_backbone(), retries=-1)
    with pytest.raises(ValueError, match="unknown integration"):
        Planner(load_backbone(), integration="euler")


def test_plan_batch_sends_one_generate_per_stage_across_samples(tmp_path):
    class Recording(KinematicBackbone):
        def __init__(self):
            super().__init__()
            self.batches = []

        def generate(self, requests, cancel=None):
            self.batches.append([r.context["stage"] for r in requests])
            return super().generate(requests, cancel)

    ds = open_dataset(write_planning_dataroot(tmp_path))
    tokens = ds.sample_tokens("scene-test")[10:13]
    bb = Recording()
    items = [PlanItem(ds.frame(t), ds.ego_motion(t)) for t in tokens]
    batched = Planner(bb).plan_batch(items)
    assert [len(b) for b in bb.batches] == [9, 3]  # 3 questions x 3 samples, then 3 stage-2 requests
    assert sorted(bb.batches[0]) == sorted(["scene_description", "critical_objects", "driving_intent"] * 3)
    single = [Planner(KinematicBackbone()).plan(it.frame, it.motion) for it in items]
    for a, b in zip(batched, single):
        assert a.pairs == b.pairs and a.status == b.status
        np.testing.assert_allclose(a.trajectory_xy, b.trajectory_xy)


def test_a_tiny_qwen2_vl_takes_several_images(ds, tiny_vlm_root):
    tokens = ds.sample_tokens("scene-test")
    frame, motion = ds.frame(tokens[12]), ds.ego_motion(tokens[12])
    history = [ds.frame(t).image_rgb for t in tokens[10:12]]
    bb = load_backbone("transformers", model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)), max_new_tokens=4)
    try:
        one = Planner(bb, retries=0).plan(frame, motion)
        three = Planner(bb, n_images=3, retries=0).plan(frame, motion, history_images=history)
    finally:
        bb.close()
    assert one.n_images == 1 and three.n_images == 3 and not three.notes
    # every image adds its vision tokens to the prompt
    assert three.stages["trajectory"].prompt_tokens > one.stages["trajectory"].prompt_tokens + 20


def test_decoding_temperature_reaches_every_ordinary_request(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    Planner(_api(chat_server, monkeypatch), decoding_temperature=0.3).plan(frame, motion)
    assert [q["body"]["temperature"] for q in chat_server.requests] == [0.3] * 4


class RunawayBackbone(KinematicBackbone):
    """Answers every request, then keeps generating: 10 MB per answer, as a model stuck in a loop does."""
    SIZE = 10_000_000

    def generate(self, requests, cancel=None):
        return [Generation((ANSWER if r.context["stage"] == "trajectory" else "The road is clear.") + " again,"
                           * (self.SIZE // 7), 0.1) for r in requests]


def test_a_runaway_answer_is_cut_before_it_is_parsed_stored_or_shown(ds):
    frame, motion = _at(ds, 12)
    r = Planner(RunawayBackbone(), retries=0).plan(frame, motion)
    assert r.status == "complete" and r.pairs[0] == (6.0, 0.01)
    assert "read the first" not in r.message  # the parser got the cut text, not 10 MB
    for name, out in r.stages.items():
        assert len(out.output) == MAX_OUTPUT_CHARS and out.cut_from_chars > RunawayBackbone.SIZE
        assert f"stage {name} answer cut from {out.cut_from_chars:,} to {MAX_OUTPUT_CHARS:,} characters" in r.notes
    assert len(r.notes) == 4
    assert len(r.stages["trajectory"].prompt) < 4 * MAX_OUTPUT_CHARS  # the stage-1 answers it quotes are cut too
    line = dumps(plan_record(frame.sample_token, "scene-test", motion, r))
    assert len(line) < 16 * MAX_OUTPUT_CHARS  # each answer and prompt kept at most once or twice, not 10 MB each
    assert json.loads(line)["stages"]["trajectory"]["cut_from_chars"] == r.stages["trajectory"].cut_from_chars


def test_an_implausible_answer_is_kept_as_written_and_reaches_the_record(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    answer = "Final answer: [" + ", ".join(["[-1.0, 0.0]"] + ["[5.0, 0.0]"] * 9) + "]"
    chat_server.reply = lambda body: "A scene." if _stage_of(body) == "stage1" else answer
    r = Planner(_api(chat_server, monkeypatch)).plan(frame, motion)
    assert r.status == "complete" and r.pairs[0] == (-1.0, 0.0) and r.retries == 0
    assert r.implausible == ("pair 1: speed -1 m/s is below 0 m/s",)
    record = plan_record(frame.sample_token, "scene-test", motion, r)
    assert record.implausible == ["pair 1: speed -1 m/s is below 0 m/s"]
