"""The switches that change a run besides backbone, prompts and method, and their identity.

The inspector's Inputs panel and `openemma-eval` both describe a run with a RunSettings; its
`identity()` (only what differs from the defaults) is stored in every results record as
`settings`, so runs with different inputs are cached, summarized and compared apart, and a
default run keeps an empty identity.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable, Literal, get_args

from openemma.backbones import CONSTRAINS, Constrain
from openemma.data import Dataset
from openemma.planner.images import ablation_seed, blank_image, noise_image, other_scene_keyframe
from openemma.planner.types import PlanItem
from openemma.planner.values import HISTORY_ABLATIONS, HistoryAblation, ablated_motion

DetectionSource = Literal["none", "gt", "detector"]
DETECTION_SOURCES: tuple[DetectionSource, ...] = get_args(DetectionSource)
# Input ablations (what a run withholds from the planner, to measure how much its plans rely on it):
# the camera images replaced by a grey frame, seeded noise or the same camera in another scene; the
# history (past speeds and curvatures) left out or the current step repeated (values.ablated_motion).
ImageAblation = Literal["none", "blank", "noise", "other-scene"]
IMAGE_ABLATIONS: tuple[ImageAblation, ...] = get_args(ImageAblation)
# `--ablate KIND=VALUE` as openemma-eval takes it: the words; history=none means no history
ABLATION_FLAG_VALUES = {"image": {"blank": "blank", "noise": "noise", "other-scene": "other-scene"},
                        "history": {"none": "no-history", "no-history": "no-history", "constant": "constant"}}
# The bounds of every number (inclusive), checked wherever settings come from: a page, a saved variant,
# a command line. 10 images are the 5 s of history; more answers or hotter sampling only cost time.
N_IMAGES_RANGE = (1, 10)
N_SAMPLES_RANGE = (1, 16)
TEMPERATURE_RANGE = (0.0, 2.0)
MAX_NEW_TOKENS_RANGE = (16, 8192)  # a backbone's answer length, as the Model tab offers it


IDENTITY_KEYS = {"ablate_image": "image_ablation", "ablate_history": "history_ablation"}  # key -> field


def parse_ablation_flags(values) -> dict[str, str]:
    """`--ablate image=blank --ablate history=constant` as RunSettings fields ({"image_ablation": "blank",
    "history_ablation": "constant"}); ValueError naming what is offered for an unknown kind or value, or a
    kind given twice."""
    out: dict[str, str] = {}
    for value in values:
        kind, sep, choice = str(value).partition("=")
        kind, choice = kind.strip(), choice.strip()
        offered = "; ".join(f"{k}={'|'.join(v)}" for k, v in ABLATION_FLAG_VALUES.items())
        if not sep or kind not in ABLATION_FLAG_VALUES or choice not in ABLATION_FLAG_VALUES[kind]:
            raise ValueError(f"--ablate {str(value)[:40]!r}: give KIND=VALUE, one of {offered}")
        field = f"{kind}_ablation"
        if field in out:
            raise ValueError(f"--ablate {kind}= given twice; a run withholds one {kind} input")
        out[field] = ABLATION_FLAG_VALUES[kind][choice]
    return out


def ablated_images(ds: Dataset, frame, ablation: ImageAblation, n_images: int = 1) -> tuple[object, list]:
    """The frame the planner is given (a copy of `frame` whose `image_rgb` is ablated) and the ablated images
    of its n_images - 1 keyframes before (as many as the keyframe has, oldest first), under an image ablation.

    blank: mid-grey frames of the camera's size; noise: uniform noise seeded from the keyframe's token and
    each image's place (the same images every time); other-scene: the front camera at the keyframe
    `images.other_scene_keyframe` picks in another scene, and that keyframe's own history images (as many
    as it has, at most as many as this keyframe has)."""
    if ablation not in IMAGE_ABLATIONS or ablation == "none":
        raise ValueError(f"image ablation must be one of {', '.join(IMAGE_ABLATIONS[1:])}, not {str(ablation)[:40]!r}")
    token = frame.sample_token
    n_before = min(ds.sample_tokens(frame.scene_name).index(token), max(0, int(n_images) - 1))
    width_px, height_px = frame.image_size_wh
    if ablation == "blank":
        current, history = blank_image(height_px, width_px), [blank_image(height_px, width_px)] * n_before
    elif ablation == "noise":
        current = noise_image(height_px, width_px, ablation_seed(token, 0))
        history = [noise_image(height_px, width_px, ablation_seed(token, n_before - k)) for k in range(n_before)]
    else:
        other = other_scene_keyframe(ds, token, n_images)
        current = ds.frame(other).image_rgb
        history = ds.history_images(other, n_before + 1)[-n_before:] if n_before else []
    sent = copy.copy(frame)
    sent.image_rgb = current  # image_rgb is a cached_property: this instance's value, the original untouched
    return sent, list(history)


def check_whole_number(name: str, value, bounds: tuple[int, int]) -> int:
    """`value` when it is a whole number within `bounds` (inclusive); ValueError naming `name` otherwise."""
    low, high = bounds
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{name} must be a whole number from {low} to {high}, not {str(value)[:40]}")
    return value


@dataclass(frozen=True)
class RunSettings:
    n_images: int = 1  # keyframes sent as images, the current one last
    detections: DetectionSource = "none"  # source of {detections}: none, gt (ground truth, an upper bound), detector
    n_samples: int = 1  # self-consistency: stage-2 answers whose per-step median is the plan
    sample_temperature: float = 0.7  # their sampling temperature
    sample_stage1: bool = False  # sample stage 1 as many times too (one chain per answer)
    carry_intent: bool = False  # keyframe t's stated intent fills {previous_intent} at t + 1
    decoding_temperature: float = 0.0  # of the ordinary requests; 0 = greedy
    image_ablation: ImageAblation = "none"  # the images sent instead of the camera's: blank, noise, other-scene
    history_ablation: HistoryAblation = "none"  # the past told instead of the measured one: no-history, constant
    constrain: Constrain = "off"  # "answer": each final answer ends with exactly n_future bounded pairs

    def __post_init__(self):
        """Refuse what no widget or flag offers (a forged page value, a hand-edited variant): ValueError
        naming the field."""
        if self.detections not in DETECTION_SOURCES:
            raise ValueError(f"detections must be one of {', '.join(DETECTION_SOURCES)}, not {str(self.detections)[:40]!r}")
        for name, allowed in (("image_ablation", IMAGE_ABLATIONS), ("history_ablation", HISTORY_ABLATIONS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, not {str(getattr(self, name))[:40]!r}")
        if self.constrain not in CONSTRAINS:
            raise ValueError(f"constrain must be one of {', '.join(CONSTRAINS)}, not {str(self.constrain)[:40]!r}")
        check_whole_number("n_images", self.n_images, N_IMAGES_RANGE)
        check_whole_number("n_samples", self.n_samples, N_SAMPLES_RANGE)
        low, high = TEMPERATURE_RANGE
        for name in ("sample_temperature", "decoding_temperature"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise ValueError(f"{name} must be a number from {low:g} to {high:g}, not {str(value)[:40]}")
        for name in ("sample_stage1", "carry_intent"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, not {str(getattr(self, name))[:40]}")

    @classmethod
    def from_identity(cls, identity: dict) -> RunSettings:
        """The settings a stored `identity()` names (a results line's or a saved variant's `settings`);
        ValueError for an unknown switch or a value no widget offers."""
        fields = dict(identity)
        if "temperature" in fields:  # the identity key of `sample_temperature`
            fields["sample_temperature"] = fields.pop("temperature")
        for key, name in IDENTITY_KEYS.items():
            if key in fields:
                fields[name] = fields.pop(key)
        try:
            return cls(**fields)
        except TypeError as exc:
            raise ValueError(f"unknown run setting ({str(exc)[-60:]})") from None

    def identity(self) -> dict:
        """The non-default switches (an empty dict for a default run)."""
        out: dict = {}
        if self.n_images > 1:
            out["n_images"] = int(self.n_images)
        if self.detections != "none":
            out["detections"] = self.detections
        if self.n_samples > 1:
            # stored as `temperature`, the key results written before the rename carry
            out.update(n_samples=int(self.n_samples), temperature=round(float(self.sample_temperature), 3))
            if self.sample_stage1:
                out["sample_stage1"] = True
        if self.carry_intent:
            out["carry_intent"] = True
        if self.decoding_temperature > 0:
            out["decoding_temperature"] = round(float(self.decoding_temperature), 3)
        if self.image_ablation != "none":
            out["ablate_image"] = self.image_ablation
        if self.history_ablation != "none":
            out["ablate_history"] = self.history_ablation
        if self.constrain != "off":
            out["constrain"] = self.constrain
        return out

    @property
    def ablated(self) -> bool:
        """Whether the run withholds an input (an ablation of the run with the same settings otherwise)."""
        return self.image_ablation != "none" or self.history_ablation != "none"

    def plan_item(self, ds: Dataset, sample_token: str, uses_images: bool,
                  detect: Callable | None = None, frame=None, motion=None) -> tuple[PlanItem, dict]:
        """The planner's inputs for one keyframe under these settings, and what to add to its record.

        History images are loaded only for a backbone that uses images; `detect(frame) ->
        (boxes, quality dict)` fills {detections} when the source is the detector. The ablations are
        applied here, so every method and backbone gets them the same way: the item's frame is a copy whose
        `image_rgb` is the ablated image (the rest of the frame, its boxes and poses, are the keyframe's) and
        its history images are ablated alike (`ablated_images`); its motion is `values.ablated_motion`.
        Detections come from the true frame (the detector sees the camera; an ablation withholds the image
        from the planner only).
        """
        frame = frame if frame is not None else ds.frame(sample_token)
        motion = motion if motion is not None else ds.ego_motion(sample_token)
        wants_history = self.n_images > 1 and uses_images
        if uses_images and self.image_ablation != "none":
            sent, history = ablated_images(ds, frame, self.image_ablation, self.n_images if wants_history else 1)
        else:
            sent, history = frame, (ds.history_images(sample_token, self.n_images) if wants_history else [])
        extra: dict = {}
        boxes = None
        if self.detections == "gt":
            boxes = frame.gt_boxes
        elif self.detections == "detector":
            if detect is None:
                raise ValueError("detections='detector' needs a detector (weights)")
            boxes, extra["detection_quality"] = detect(frame)
        return PlanItem(sent, ablated_motion(motion, self.history_ablation), detections=boxes,
                        history_images=history), extra

    def planner_options(self) -> dict:
        """Keyword arguments of `Planner` for these settings."""
        return {"n_images": int(self.n_images), "n_samples": int(self.n_samples),
                "sample_temperature": float(self.sample_temperature), "sample_stage1": bool(self.sample_stage1),
                "decoding_temperature": float(self.decoding_temperature), "constrain": self.constrain}
