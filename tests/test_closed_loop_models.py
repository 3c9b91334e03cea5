"""A tiny random-weight VLM drives a closed-loop rollout through the real planner (the models tier)."""
from __future__ import annotations

from openemma.backbones import load_backbone
from openemma.closed_loop.runner import RolloutSpec, run_rollout
from openemma.planner import Planner
from openemma.planner.settings import RunSettings
from tests.tiny_vlms import build_tiny_vlm


def test_a_tiny_vlm_plans_every_step_of_a_rollout_from_the_rendered_frames(tiny_vlm_root, tmp_path):
    model = build_tiny_vlm("qwen2_vl", tiny_vlm_root)
    backbone = load_backbone("transformers", model=str(model), max_new_tokens=8, generate_kwargs={"min_new_tokens": 8})
    try:
        planner = Planner(backbone, method="openemma", retries=0, n_images=2)
        outcome = run_rollout(RolloutSpec("scene-0002", start_keyframe=3, max_steps=2), planner, tmp_path,
                              RunSettings(n_images=2, carry_intent=True))
    finally:
        backbone.close()
    assert outcome.end is not None and outcome.end["reason"] in ("step_limit", "collision", "off_road")
    assert len(outcome.steps) == 2 or outcome.end["reason"] != "step_limit"
    first = outcome.steps[0]
    assert set(first["stages"]) == {"scene_description", "critical_objects", "driving_intent", "trajectory"}
    assert all(st["output"] for st in first["stages"].values())  # the model answered every stage
    assert first["identity"]["backbone"] == backbone.name
    # a random model's answer rarely parses: the step says whether its pair or the fallback was executed
    assert first["executed"]["fallback"] == (not first["plan"]["pairs"])
    if len(outcome.steps) > 1:  # the second step was sent the first step's frame as well
        assert "2 images" in outcome.steps[1]["stages"]["trajectory"]["prompt"]
    assert outcome.end["scores"]["planner_s_mean"] > 0
