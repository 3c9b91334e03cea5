"""Input ablations on a tiny random-weight model (issue 27 item 6): each ablation changes only what it names
in the requests the model gets, the model's answers change without the image, and the kinematic baseline
beside it is reported as not affected by the image ablation."""
from __future__ import annotations

import numpy as np
import pytest

from openemma.backbones import load_backbone
from openemma.data import open_dataset
from openemma.evaluation.compare import NOT_RERUN, Run, ablation_rows
from openemma.evaluation.plan_records import plan_records
from openemma.planner import Planner
from openemma.planner.images import ABLATION_GREY
from openemma.planner.settings import RunSettings

from .tiny_vlms import build_tiny_vlm


@pytest.fixture(scope="module")
def tiny(tiny_vlm_root):
    """The tiny LLaVA-NeXT (of the four, the one whose greedy answers follow the image most), each request kept."""
    backbone = load_backbone("transformers", model=str(build_tiny_vlm("llava_next", tiny_vlm_root)),
                             max_new_tokens=8, generate_kwargs={"min_new_tokens": 8})
    seen: list = []
    generate = backbone.generate

    def recording(requests, cancel=None):
        seen.extend(requests)
        return generate(requests, cancel)
    backbone.generate = recording
    yield backbone, seen
    backbone.close()


def _plan(ds, backbone, seen, tokens, settings):
    seen.clear()
    planned = plan_records(ds, Planner(backbone, method="zero-shot", retries=0), tokens, settings)
    return [p.record for p in planned], list(seen)


def test_a_tiny_models_answers_change_without_the_image_and_the_kinematic_baseline_is_not_affected(demo_root, tiny):
    ds = open_dataset(demo_root)
    tokens = [ds.sample_tokens(scene)[12] for scene in ("scene-0001", "scene-0003")]
    backbone, seen = tiny
    plain, plain_requests = _plan(ds, backbone, seen, tokens, RunSettings())
    blank, blank_requests = _plan(ds, backbone, seen, tokens, RunSettings(image_ablation="blank"))
    constant, constant_requests = _plan(ds, backbone, seen, tokens, RunSettings(history_ablation="constant"))
    for p, b, c in zip(plain_requests, blank_requests, constant_requests):
        assert b.user == p.user and b.system == p.system  # the image ablation leaves the text alone
        (image,) = b.images
        assert np.all(image == ABLATION_GREY) and not np.all(p.images[0] == ABLATION_GREY)
        assert c.images[0] is not None and np.array_equal(c.images[0], p.images[0])  # and the history one the image
        assert c.user != p.user and len(set(c.context["past_speed_mps"])) == 1
    assert all(r.settings == {"ablate_image": "blank"} and r.n_images == 1 for r in blank)
    kinematic = [p.record for p in plan_records(ds, Planner(load_backbone(), method="zero-shot"), tokens)]
    runs = [Run.of(name, records, "stp3") for name, records in
            (("tiny", plain), ("tiny blank", blank), ("kinematic", kinematic))]
    rows = {(r.model, r.ablation): r for r in ablation_rows(runs)}
    assert rows["tiny", "image=blank"].n_answer_changed >= 1  # the random model reads the image
    assert rows["kinematic", "image (any)"].note == NOT_RERUN and rows["kinematic", "image (any)"].reliance == 0.0


def test_under_constrained_answers_the_tiny_models_plan_itself_moves_without_the_image(demo_root, tiny):
    """With `--constrain answer` the random model's answers parse, so its image reliance is a number: the plans
    of the blank-image run differ from the plain run's at 3 s (issue 27 item 6, with issue 29's constraint)."""
    ds = open_dataset(demo_root)
    tokens = [ds.sample_tokens(scene)[12] for scene in ("scene-0001", "scene-0003")]
    backbone, seen = tiny
    runs = {}
    for name, settings in (("tiny", RunSettings(constrain="answer")),
                           ("tiny blank", RunSettings(constrain="answer", image_ablation="blank"))):
        planner = Planner(backbone, method="zero-shot", retries=0, max_new_tokens=240, **settings.planner_options())
        records = [p.record for p in plan_records(ds, planner, tokens, settings)]
        assert all(r.status == "complete" and len(r.pairs) == r.n_future for r in records)
        runs[name] = Run.of(name, records, "stp3")
    (row,) = [r for r in ablation_rows(list(runs.values())) if r.ablation == "image=blank"]
    assert row.n_changed >= 1 and row.reliance is not None and row.reliance > 0
