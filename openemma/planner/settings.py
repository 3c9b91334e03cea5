"""The switches that change a run besides backbone, prompts and method, and their identity.

The inspector's Inputs panel and `openemma-eval` both describe a run with a RunSettings; its
`identity()` (only what differs from the defaults) is stored in every results record as
`settings`, so runs with different inputs are cached, summarized and compared apart, and a
default run keeps an empty identity.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal, get_args

from openemma.data import Dataset
from openemma.planner.types import PlanItem

DetectionSource = Literal["none", "gt", "detector"]
DETECTION_SOURCES: tuple[DetectionSource, ...] = get_args(DetectionSource)
# The bounds of every number (inclusive), checked wherever settings come from: a page, a saved variant,
# a command line. 10 images are the 5 s of history; more answers or hotter sampling only cost time.
N_IMAGES_RANGE = (1, 10)
N_SAMPLES_RANGE = (1, 16)
TEMPERATURE_RANGE = (0.0, 2.0)
MAX_NEW_TOKENS_RANGE = (16, 8192)  # a backbone's answer length, as the Model tab offers it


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

    def __post_init__(self):
        """Refuse what no widget or flag offers (a forged page value, a hand-edited variant): ValueError
        naming the field."""
        if self.detections not in DETECTION_SOURCES:
            raise ValueError(f"detections must be one of {', '.join(DETECTION_SOURCES)}, not {str(self.detections)[:40]!r}")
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
        return out

    def plan_item(self, ds: Dataset, sample_token: str, uses_images: bool,
                  detect: Callable | None = None, frame=None, motion=None) -> tuple[PlanItem, dict]:
        """The planner's inputs for one keyframe under these settings, and what to add to its record.

        History images are loaded only for a backbone that uses images; `detect(frame) ->
        (boxes, quality dict)` fills {detections} when the source is the detector.
        """
        frame = frame if frame is not None else ds.frame(sample_token)
        motion = motion if motion is not None else ds.ego_motion(sample_token)
        history = ds.history_images(sample_token, self.n_images) if self.n_images > 1 and uses_images else []
        extra: dict = {}
        boxes = None
        if self.detections == "gt":
            boxes = frame.gt_boxes
        elif self.detections == "detector":
            if detect is None:
                raise ValueError("detections='detector' needs a detector (weights)")
            boxes, extra["detection_quality"] = detect(frame)
        return PlanItem(frame, motion, detections=boxes, history_images=history), extra

    def planner_options(self) -> dict:
        """Keyword arguments of `Planner` for these settings."""
        return {"n_images": int(self.n_images), "n_samples": int(self.n_samples),
                "sample_temperature": float(self.sample_temperature), "sample_stage1": bool(self.sample_stage1),
                "decoding_temperature": float(self.decoding_temperature)}
