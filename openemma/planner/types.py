"""What the planner takes and gives: one keyframe to plan, each stage's output, the plan."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from openemma.parsing import Status


@dataclass
class StageOutput:
    prompt: str  # the user text sent (the image goes with it)
    output: str  # the raw text received
    seconds: float
    system: str = ""
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    finish_reason: str | None = None
    edited: bool = False  # a stage-1 text the user supplied instead of the model's
    status: Status | None = None  # stage 2 only: the parse status of this output
    message: str = ""
    cut_from_chars: int | None = None  # the output's length before it was cut to MAX_OUTPUT_CHARS
    removed_tokens: dict[str, int] = field(default_factory=dict)  # special tokens taken out of it, by count


@dataclass
class PlanResult:
    method: str
    backbone: str
    prompt_hash: str
    stages: dict[str, StageOutput]
    pairs: list[tuple[float, float]]
    status: Status
    message: str
    trajectory_xy: np.ndarray  # (<= n_future, 2) ego frame at t = dt .. ; empty when nothing parsed
    intent: str | None  # the stated driving intent, to carry to the next keyframe
    retries: int  # stage-2 tries beyond the first
    attempts: list[StageOutput] = field(default_factory=list)  # every stage-2 try, in order
    seconds: float = 0.0
    samples: list[list[tuple[float, float]]] = field(default_factory=list)  # self-consistency: complete answers
    samples_xy: list[np.ndarray] = field(default_factory=list)  # their trajectories
    spread: dict = field(default_factory=dict)  # per-step std of speed_mps, curvature_per_m and position (xy_m)
    notes: list[str] = field(default_factory=list)  # what was sent differently from what was asked
    stage1_chains: list[dict[str, StageOutput]] = field(default_factory=list)  # sampled stage-1 chains after the first
    n_images: int = 1  # images sent with each request
    n_future: int = 10  # pairs asked for (the method's unless the planner was given another number)
    convention: str = "stp3"  # the method's scoring convention (an openemma.metrics convention name)
    implausible: tuple[str, ...] = ()  # the chosen answer's values no car drives, kept as written (ParseResult's)


@dataclass
class PlanItem:
    """One keyframe to plan: its Frame, EgoMotion and the optional inputs of `Planner.plan`."""
    frame: object
    motion: object
    prev_intent: str | None = None
    detections: object = None
    stage1: Mapping[str, str] | None = None
    history_images: Sequence = ()  # images of past keyframes, oldest first (for n_images > 1)
