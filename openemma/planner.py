"""The OpenEMMA pipeline: stage-1 chain of thought, stage-2 speed/curvature, parsing, integration.

Stage 1 asks three questions that do not depend on each other (scene, critical objects, intent),
so they go to the backbone as ONE batched `generate` (a batch of 3 for transformers, concurrent
requests for APIs). Stage 2 sends the motion history and the stage-1 answers and parses
[speed, curvature] pairs; it is retried, with sampling, only while the answer does not parse
completely. Every prompt sent and every output received is kept in the result.

The kinematic backbone and any other backbone that ignores images are never handed the image,
so planning with them does not decode it.
"""
from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from .backbones import Backbone, BackboneError, GenerationRequest
from .backbones.base import check_cancel
from .kinematics import METHODS as INTEGRATION_METHODS, integrate
from .parsing import ParseResult, parse_speed_curvature
from .prompts import STAGE1_KEYS, PromptSet

METHODS = ("openemma", "zero-shot")
TRAJECTORY = "trajectory"
_RANK = {"complete": 3, "partial": 2, "invalid": 1, "none": 0}
MAX_DETECTIONS_LISTED = 20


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
    status: str | None = None  # stage 2 only: the parse status of this output
    message: str = ""


@dataclass
class PlanResult:
    method: str
    backbone: str
    prompt_hash: str
    stages: dict[str, StageOutput]
    pairs: list[tuple[float, float]]
    status: str
    message: str
    trajectory_xy: np.ndarray  # (<= n_future, 2) ego frame at t = dt .. ; empty when nothing parsed
    intent: str | None  # the stated driving intent, to carry to the next keyframe
    retries: int  # stage-2 tries beyond the first
    attempts: list[StageOutput] = field(default_factory=list)  # every stage-2 try, in order
    seconds: float = 0.0

    def to_dict(self) -> dict:
        """Plain JSON types, for results files."""
        return {"method": self.method, "backbone": self.backbone, "prompt_hash": self.prompt_hash,
                "stages": {k: asdict(v) for k, v in self.stages.items()},
                "pairs": [list(p) for p in self.pairs], "status": self.status, "message": self.message,
                "trajectory_xy": np.asarray(self.trajectory_xy).tolist(), "intent": self.intent,
                "retries": self.retries, "attempts": [asdict(a) for a in self.attempts], "seconds": self.seconds}


def past_steps(motion) -> tuple[list[float], list[float]]:
    """Speeds and curvatures of the measured past steps, oldest first (EgoMotion's [0] only repeats [1])."""
    n = int(motion.n_past)
    if n == 0:
        return [], []
    return [float(v) for v in motion.past_speed_mps[-n:]], [float(k) for k in motion.past_curvature_per_m[-n:]]


def history_pairs(motion) -> list[tuple[float, float]]:
    """The past steps rounded as the prompt shows them (and as the parser compares them)."""
    return [(round(v, 2), round(k, 4)) for v, k in zip(*past_steps(motion))]


def history_text(pairs: Sequence[tuple[float, float]]) -> str:
    if not pairs:
        return "not available (this is the first keyframe of the scene)"
    return "[" + ", ".join(f"[{v:.2f}, {k:.4f}]" for v, k in pairs) + "]"


def detections_text(detections) -> str:
    """Boxes (objects with .center in the ego frame, .category) as lines, nearest first; text passes through."""
    if detections is None:
        return "not available"
    if isinstance(detections, str):
        return detections
    boxes = sorted(detections, key=lambda b: float(np.hypot(b.center[0], b.center[1])))
    if not boxes:
        return "none detected"
    lines = []
    for b in boxes[:MAX_DETECTIONS_LISTED]:
        x, y = float(b.center[0]), float(b.center[1])
        side = f"{abs(y):.1f} m to the {'left' if y >= 0 else 'right'}"
        lines.append(f"- {b.category}: {x:.1f} m {'ahead' if x >= 0 else 'behind'}, {side}")
    return "\n".join(lines)


@dataclass
class PlanItem:
    """One keyframe to plan: its Frame, EgoMotion and the optional inputs of `Planner.plan`."""
    frame: object
    motion: object
    prev_intent: str | None = None
    detections: object = None
    stage1: Mapping[str, str] | None = None


class Planner:
    """Plans one keyframe with a backbone and a prompt set; see `plan`."""

    def __init__(self, backbone: Backbone, prompts: PromptSet | None = None, method: str = "openemma",
                 retries: int = 2, retry_temperature: float = 0.7, max_new_tokens: int | None = None,
                 n_future: int = 10, dt_s: float = 0.5, integration: str = "paper", batch_stage1: bool = True):
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
        if integration not in INTEGRATION_METHODS:
            raise ValueError(f"unknown integration {integration!r}; choose one of {INTEGRATION_METHODS}")
        if int(retries) < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.backbone = backbone
        self.prompts = prompts or PromptSet.default()
        self.method = method
        self.retries = int(retries)
        self.retry_temperature = float(retry_temperature)
        self.max_new_tokens = max_new_tokens
        self.n_future = int(n_future)
        self.dt_s = float(dt_s)
        self.integration = integration
        self.batch_stage1 = batch_stage1

    # --- requests -------------------------------------------------------------------------------
    def _values(self, motion, prev_intent, detections) -> dict:
        return {"history": history_text(history_pairs(motion)), "detections": detections_text(detections),
                "n_future": self.n_future, "dt_s": f"{self.dt_s:g}", "horizon_s": f"{self.n_future * self.dt_s:g}",
                "previous_intent": prev_intent or "none stated"}

    def _request(self, key: str, stage: str, frame, motion, values: dict, temperature: float = 0.0) -> GenerationRequest:
        speeds, curvs = past_steps(motion)
        return GenerationRequest(
            user=self.prompts.render(key, **values), system=self.prompts.render("system", **values),
            images=(frame.image_rgb,) if self.backbone.uses_images else (),
            temperature=temperature, max_new_tokens=self.max_new_tokens,
            context={"stage": stage, "n_future": self.n_future, "dt_s": self.dt_s,
                     "past_speed_mps": speeds, "past_curvature_per_m": curvs})

    def _generate(self, requests: list[GenerationRequest], cancel) -> list:
        check_cancel(cancel)
        gens = self.backbone.generate(requests, cancel=cancel)
        if len(gens) != len(requests):
            raise BackboneError(f"{self.backbone.name} returned {len(gens)} answers for {len(requests)} requests")
        check_cancel(cancel)
        return gens

    @staticmethod
    def _stage(request: GenerationRequest, gen) -> StageOutput:
        return StageOutput(request.user, gen.text, gen.seconds, request.system, gen.prompt_tokens,
                           gen.completion_tokens, gen.finish_reason)

    # --- stages -----------------------------------------------------------------------------------
    def _stage1_requests(self, item: "PlanItem", values: dict) -> list[GenerationRequest]:
        keys = {"scene_description": "scene_description", "critical_objects": "critical_objects",
                "driving_intent": "driving_intent_update" if item.prev_intent else "driving_intent"}
        return [self._request(keys[s], s, item.frame, item.motion, values) for s in STAGE1_KEYS]

    def run_stage1(self, frame, motion, prev_intent: str | None = None, detections=None,
                   cancel: threading.Event | None = None) -> dict[str, StageOutput]:
        """The three chain-of-thought questions, as one batch (or one by one with batch_stage1=False)."""
        item = PlanItem(frame, motion, prev_intent, detections)
        requests = self._stage1_requests(item, self._values(motion, prev_intent, detections))
        gens = self._generate_stage1(requests, cancel)
        return {s: self._stage(r, g) for s, r, g in zip(STAGE1_KEYS, requests, gens)}

    def _generate_stage1(self, requests: list[GenerationRequest], cancel) -> list:
        if self.batch_stage1:
            return self._generate(requests, cancel)
        return [g for r in requests for g in self._generate([r], cancel)]

    def plan(self, frame, motion, prev_intent: str | None = None, detections=None,
             stage1: Mapping[str, str] | None = None, cancel: threading.Event | None = None,
             on_stage: Callable[[str, StageOutput], None] | None = None) -> PlanResult:
        """Plan one keyframe.

        frame: has `image_rgb` (a Frame); motion: its EgoMotion; prev_intent: the previous keyframe's
        `intent`; detections: boxes or text for the {detections} placeholder. stage1: user-edited
        texts for the three stage-1 keys; stage 1 is then not run ("run stage 2 only").
        cancel: set it from another thread to stop; `Cancelled` is raised. on_stage(name, output)
        is called as each stage finishes.
        """
        return self.plan_batch([PlanItem(frame, motion, prev_intent, detections, stage1)], cancel, on_stage)[0]

    def plan_batch(self, items: Sequence["PlanItem"], cancel: threading.Event | None = None,
                   on_stage: Callable[[str, StageOutput], None] | None = None) -> list[PlanResult]:
        """Plan several keyframes with one `generate` per stage (the batching across samples of an
        evaluation): every stage-1 question of every item, then every stage-2 request, then the
        retries of the items whose answer did not parse. Results come back in item order."""
        t0 = time.perf_counter()
        values = [self._values(it.motion, it.prev_intent, it.detections) for it in items]
        stages: list[dict[str, StageOutput]] = [{} for _ in items]
        if self.method == "openemma":
            batch: list[tuple[int, GenerationRequest]] = []
            for i, it in enumerate(items):
                if it.stage1 is None:
                    batch += [(i, r) for r in self._stage1_requests(it, values[i])]
                    continue
                missing = [k for k in STAGE1_KEYS if k not in it.stage1]
                if missing:
                    raise ValueError(f"stage1 texts lack {missing}; give all of {list(STAGE1_KEYS)}")
                stages[i] = {k: StageOutput("", str(it.stage1[k]), 0.0, edited=True) for k in STAGE1_KEYS}
            gens = self._generate_stage1([r for _, r in batch], cancel) if batch else []
            for (i, r), g in zip(batch, gens):
                stages[i][r.context["stage"]] = self._stage(r, g)
            for i in range(len(items)):
                if on_stage:
                    for name, out in stages[i].items():
                        on_stage(name, out)
                values[i].update({k: stages[i][k].output.strip() or "(no answer)" for k in STAGE1_KEYS})
            key = "trajectory"
            intents = [st["driving_intent"].output.strip() for st in stages]
        else:
            if any(it.stage1 is not None for it in items):
                raise ValueError("method 'zero-shot' has no stage 1; drop stage1= or use method='openemma'")
            key, intents = "zero_shot", [None] * len(items)

        histories = [history_pairs(it.motion) for it in items]
        attempts: list[list[tuple[StageOutput, ParseResult]]] = [[] for _ in items]
        pending = list(range(len(items)))
        for attempt in range(self.retries + 1):
            temperature = 0.0 if attempt == 0 else self.retry_temperature
            requests = [self._request(key, TRAJECTORY, items[i].frame, items[i].motion, values[i], temperature)
                        for i in pending]
            for i, request, gen in zip(pending, requests, self._generate(requests, cancel)):
                parsed = parse_speed_curvature(gen.text, history=histories[i], n_future=self.n_future)
                out = self._stage(request, gen)
                out.status, out.message = parsed.status, parsed.message
                attempts[i].append((out, parsed))
            pending = [i for i in pending if attempts[i][-1][1].status != "complete"]
            if not pending:
                break
        results = []
        for i in range(len(items)):
            best_out, best = max(attempts[i], key=lambda a: (_RANK[a[1].status], len(a[1].pairs)))
            stages[i][TRAJECTORY] = best_out
            if on_stage:
                on_stage(TRAJECTORY, best_out)
            if best.pairs:
                speeds, curvs = zip(*best.pairs)
                trajectory = integrate(speeds, curvs, self.dt_s, method=self.integration)
            else:
                trajectory = np.zeros((0, 2))
            results.append(PlanResult(self.method, self.backbone.name, self.prompts.hash, stages[i], list(best.pairs),
                                      best.status, best.message, trajectory, intents[i], len(attempts[i]) - 1,
                                      [a for a, _ in attempts[i]], time.perf_counter() - t0))
        return results
