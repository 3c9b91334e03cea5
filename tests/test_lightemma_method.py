"""The lightemma method: three chained calls (scene, intent, 6 pairs for 3 s), its horizon and convention,
batching across samples, retries, stage 2 alone and cancel, with the kinematic backbone, an
OpenAI-compatible server and a tiny transformers model."""
import threading

import numpy as np
import pytest

from openemma.backbones import Cancelled, Generation, load_backbone
from openemma.backbones.kinematic import KinematicBackbone
from openemma.kinematics import integrate
from openemma.metrics import ALL_CONVENTIONS
from openemma.planner import METHOD_SPECS, METHODS, PlanItem, Planner
from openemma.prompts import PromptSet

from .chat_server import user_text
from .plan_frames import CURVS, SPEEDS
from .plan_frames import at_keyframe as _at
from .tiny_vlms import build_tiny_vlm

CHAIN = ["scene_description", "driving_intent", "trajectory"]
KEY_ENV = "OPENEMMA_TEST_API_KEY"


class Numbered(KinematicBackbone):
    """The kinematic backbone, recording each generate's stages and numbering every non-trajectory answer."""

    def __init__(self):
        super().__init__()
        self.calls, self.n = [], 0

    def generate(self, requests, cancel=None):
        self.calls.append([r.context["stage"] for r in requests])
        out = []
        for r, gen in zip(requests, super().generate(requests, cancel)):
            if r.context["stage"] != "trajectory":
                self.n += 1
                gen = Generation(f"answer {self.n} ({r.context['stage']})", gen.seconds)
            out.append(gen)
        return out


def test_the_methods_carry_their_horizon_and_convention():
    assert METHODS == ("openemma", "zero-shot", "lightemma")
    light = METHOD_SPECS["lightemma"]
    assert [s.name for s in light.stages] == CHAIN and light.chained
    assert [s.key for s in light.stages] == ["lightemma_scene", "lightemma_intent", "lightemma_waypoints"]
    assert (light.n_future, light.n_past, light.convention) == (6, 6, "lightemma")
    for name in ("openemma", "zero-shot"):
        spec = METHOD_SPECS[name]
        assert (spec.n_future, spec.n_past, spec.convention, spec.chained) == (10, 10, "stp3", False)
    assert [s.key for s in METHOD_SPECS["zero-shot"].stages] == ["zero_shot"]
    assert {s.convention for s in METHOD_SPECS.values()} <= set(ALL_CONVENTIONS)
    assert all(s.key in PromptSet.default().prompts for spec in METHOD_SPECS.values() for s in spec.stages)
    bb = load_backbone()
    assert Planner(bb, method="lightemma").n_future == 6 and Planner(bb).n_future == 10
    assert Planner(bb, method="lightemma", n_future=8).n_future == 8


def test_three_chained_calls_each_given_the_answers_before_it(ds):
    frame, motion = _at(ds, 12)
    bb = Numbered()
    seen = []
    r = Planner(bb, method="lightemma").plan(frame, motion, on_stage=lambda name, out: seen.append(name))
    assert bb.calls == [[s] for s in CHAIN] and seen == CHAIN and list(r.stages) == CHAIN
    scene, intent, plan = (r.stages[s] for s in CHAIN)
    assert scene.output == "answer 1 (scene_description)" and intent.output == "answer 2 (driving_intent)"
    assert scene.prompt.startswith("You are looking through the front camera") and "answer 1" not in scene.prompt
    assert "You described the scene\nlike this: answer 1 (scene_description)" in intent.prompt
    assert "answer 1 (scene_description)" in plan.prompt and "What you decided to do: answer 2 (driving_intent)" \
        in plan.prompt
    history = "[" + ", ".join(f"[{s:.2f}, {c:.4f}]" for s, c in zip(SPEEDS[6:12], CURVS[6:12])) + "]"
    assert f"0.5 s apart: {history}\n" in intent.prompt and f"0.5 s apart: {history}\n" in plan.prompt  # 3 s
    assert "next 3 s" in intent.prompt and "next 6 steps" in plan.prompt and "exactly 6 pairs" in plan.prompt
    assert "Final answer: [(v_1, k_1), (v_2, k_2), ..., (v_6, k_6)]" in plan.prompt
    assert all(s.system == PromptSet.default().prompts["system"] for s in r.stages.values())
    assert r.status == "complete" and r.method == "lightemma" and r.retries == 0
    assert (r.n_future, r.convention) == (6, "lightemma") and r.intent == intent.output
    v, k = SPEEDS[11], CURVS[11]
    assert r.pairs == [(pytest.approx(v, abs=1e-3), pytest.approx(k, abs=1e-5))] * 6
    np.testing.assert_allclose(r.trajectory_xy, integrate([v] * 6, [k] * 6, 0.5), atol=1e-2)


def test_openemma_and_zero_shot_keep_their_horizon(ds):
    frame, motion = _at(ds, 12)
    for method, convention in (("openemma", "stp3"), ("zero-shot", "stp3")):
        r = Planner(load_backbone(), method=method).plan(frame, motion)
        assert (r.n_future, r.convention, len(r.pairs)) == (10, convention, 10)
        assert "Plan the next 5 s" in r.stages["trajectory"].prompt


def test_plan_batch_batches_each_step_of_the_chain_across_samples(ds):
    items = [PlanItem(*_at(ds, i)) for i in (10, 11, 12)]
    bb = Numbered()
    batched = Planner(bb, method="lightemma").plan_batch(items)
    assert bb.calls == [[s] * 3 for s in CHAIN]
    scenes = [r.stages["scene_description"].output for r in batched]
    assert len(set(scenes)) == 3  # each item's intent prompt quotes its own scene answer
    for r, scene in zip(batched, scenes):
        assert scene in r.stages["driving_intent"].prompt and r.stages["driving_intent"].output in \
            r.stages["trajectory"].prompt
    for it, a in zip(items, batched):
        b = Planner(Numbered(), method="lightemma").plan(it.frame, it.motion)
        assert a.pairs == b.pairs and a.status == b.status == "complete" and len(a.pairs) == 6
    bb = Numbered()
    r = Planner(bb, method="lightemma", n_samples=3, sample_stage1=True).plan_batch(items[:2])[0]
    assert bb.calls == [[s] * 6 for s in CHAIN]  # 2 items x 3 chains per step
    assert len(r.stage1_chains) == 2 and r.stage1_chains[0]["scene_description"].output in \
        r.stage1_chains[0]["driving_intent"].prompt


def test_stage2_only_previous_intent_and_cancel(ds):
    frame, motion = _at(ds, 12)
    bb = Numbered()
    edited = {"scene_description": "EDITED: a bus stops ahead.", "driving_intent": "EDITED: slow down behind it."}
    r = Planner(bb, method="lightemma").plan(frame, motion, stage1=edited)
    assert bb.calls == [["trajectory"]] and r.intent == edited["driving_intent"]
    assert all(r.stages[k].edited and text in r.stages["trajectory"].prompt for k, text in edited.items())
    with pytest.raises(ValueError, match=r"stage1 texts lack \['driving_intent'\]"):
        Planner(bb, method="lightemma").plan(frame, motion, stage1={"scene_description": "x"})
    prompts = PromptSet.default().replace(lightemma_intent="Before: {previous_intent}. Now: {scene_description}")
    r = Planner(Numbered(), prompts, method="lightemma").plan(frame, motion, prev_intent="keep the lane")
    assert r.stages["driving_intent"].prompt == "Before: keep the lane. Now: answer 1 (scene_description)"
    assert r.prompt_hash == prompts.hash != PromptSet.default().hash
    cancel, bb = threading.Event(), Numbered()
    with pytest.raises(Cancelled):
        Planner(bb, method="lightemma").plan(frame, motion, cancel=cancel, on_stage=lambda name, out: cancel.set())
    assert bb.calls == [["scene_description"]]  # the chain stops before the intent is asked


def test_the_server_sees_the_chain_in_order_and_retries_the_pairs(ds, chat_server, monkeypatch):
    frame, motion = _at(ds, 12)
    replies = iter(["A truck waits at the light.", "Stop behind the truck.",
                    "Final answer: [(3.0, 0.0), (2.0, 0.0)]",
                    "Final answer: [" + ", ".join(f"({3 - 0.5 * i:.1f}, -0.001)" for i in range(6)) + "]"])
    chat_server.reply = lambda body: next(replies)
    monkeypatch.setenv(KEY_ENV, "sk-test-lightemma")
    bb = load_backbone("openai-compatible", model="m", base_url=chat_server.url, api_key_env=KEY_ENV, backoff_s=0.01)
    r = Planner(bb, method="lightemma", retries=2).plan(frame, motion)
    texts = [user_text(q["body"]) for q in chat_server.requests]
    assert len(texts) == 4 and texts[0].startswith("You are looking through") and "described" not in texts[0]
    assert "like this: A truck waits at the light." in texts[1] and "Final answer:" not in texts[1]
    assert "A truck waits at the light." in texts[2] and "What you decided to do: Stop behind the truck." in texts[2]
    assert texts[3] == texts[2]  # the retry asks the same, sampled
    assert [q["body"]["temperature"] for q in chat_server.requests] == [0.0, 0.0, 0.0, 0.7]
    assert chat_server.max_in_flight == 1  # one call after the other
    assert [a.status for a in r.attempts] == ["partial", "complete"] and r.retries == 1
    assert r.status == "complete" and r.pairs == [(3 - 0.5 * i, -0.001) for i in range(6)]
    assert r.intent == "Stop behind the truck." and len(r.trajectory_xy) == 6


def test_a_tiny_transformers_model_runs_the_chain(ds, tiny_vlm_root):
    frame, motion = _at(ds, 12)
    bb = load_backbone("transformers", model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)), max_new_tokens=6,
                       generate_kwargs={"min_new_tokens": 6})
    try:
        r = Planner(bb, method="lightemma", retries=0).plan(frame, motion)
    finally:
        bb.close()
    assert list(r.stages) == CHAIN and (r.n_future, r.convention) == (6, "lightemma")
    for name, out in r.stages.items():
        assert out.prompt_tokens > 50 and out.completion_tokens == 6 and out.seconds > 0, name
    scene, intent = r.stages["scene_description"].output.strip(), r.stages["driving_intent"].output.strip()
    assert scene in r.stages["driving_intent"].prompt and scene in r.stages["trajectory"].prompt
    assert intent in r.stages["trajectory"].prompt and r.intent == intent
    assert len(r.trajectory_xy) == len(r.pairs) <= 6
