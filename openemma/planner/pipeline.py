"""The planning pipeline: a method's reasoning stages, then speed/curvature pairs, parsing, integration.

A method (methods.METHOD_SPECS) names the stages. OpenEMMA's stage 1 asks three questions that do
not depend on each other (scene, critical objects, intent), so they go to the backbone as ONE
batched `generate` (a batch of 3 for transformers, concurrent requests for APIs); LightEMMA's
chain sends one `generate` per stage, each prompt filled with the answers before it. The final
stage sends the motion history and those answers and parses [speed, curvature] pairs; it is
retried, with sampling, only while the answer does not parse completely. Across the items of
`plan_batch`, every step is one `generate`. Every prompt sent and every output received is kept
in the result; an output longer than MAX_OUTPUT_CHARS (a runaway generation) is cut there on
arrival, before it is parsed, stored or shown, and the result's notes say so. The backbone's special
tokens (`Backbone.special_tokens`: `<|image_pad|>`, `<image>`, ...) are taken out of every answer and
every edited stage-1 text at the same point, also with a note: answers go verbatim into later prompts,
where an image marker with no image makes the processor or server refuse the request.

The kinematic backbone and any other backbone that ignores images are never handed the image,
so planning with them does not decode it.

With `constrain="answer"` every final (trajectory) request, retries and samples included, carries an
`AnswerFormat`: the backbone makes the answer end with the marker and exactly n_future bounded pairs
(a grammar for transformers models, a JSON schema for servers); the reasoning stages stay free text.
The answer is parsed as any other, so its record looks the same.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Mapping, Sequence

import numpy as np

from openemma.backbones import Backbone, BackboneError, GenerationRequest
from openemma.backbones.base import CONSTRAINS, AnswerFormat, check_cancel, remove_special_tokens
from openemma.kinematics import METHODS as INTEGRATION_METHODS, integrate
from openemma.parsing import MAX_OUTPUT_CHARS, ParseResult, parse_speed_curvature
from openemma.planner.images import MAX_IMAGES, MULTI_IMAGE_LONG_SIDE_PX, MULTI_IMAGE_NOTE, cap_long_side
from openemma.planner.methods import METHOD_SPECS, METHODS, TRAJECTORY, StageSpec
from openemma.planner.types import PlanItem, PlanResult, StageOutput
from openemma.planner.values import detections_text, history_pairs, history_text, past_steps
from openemma.prompts import PromptSet

_RANK = {"complete": 3, "partial": 2, "invalid": 1, "none": 0}


class Planner:
    """Plans one keyframe with a backbone and a prompt set; see `plan`."""

    def __init__(self, backbone: Backbone, prompts: PromptSet | None = None, method: str = "openemma",
                 retries: int = 2, retry_temperature: float = 0.7, max_new_tokens: int | None = None,
                 n_future: int | None = None, dt_s: float = 0.5, integration: str = "paper", batch_stage1: bool = True,
                 n_images: int = 1, n_samples: int = 1, sample_temperature: float = 0.7, sample_stage1: bool = False,
                 decoding_temperature: float = 0.0, constrain: str = "off"):
        """n_future: pairs predicted (default: the method's, 10 or 6).
        n_images: keyframes sent as images (1 = the current one, up to 10 = the last 5 s).
        n_samples > 1: self-consistency: that many stage-2 answers at `sample_temperature` (and,
        with sample_stage1, that many stage-1 chains), the trajectory from their per-step median.
        decoding_temperature: of the ordinary requests (0 = greedy decoding, the default).
        constrain: "answer" makes each final answer end with exactly n_future bounded pairs; "off" (default)."""
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
        if integration not in INTEGRATION_METHODS:
            raise ValueError(f"unknown integration {integration!r}; choose one of {INTEGRATION_METHODS}")
        if int(retries) < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.backbone = backbone
        self.prompts = prompts or PromptSet.default()
        self.method = method
        self.spec = METHOD_SPECS[method]
        self.retries = int(retries)
        self.retry_temperature = float(retry_temperature)
        self.max_new_tokens = max_new_tokens
        self.n_future = self.spec.n_future if n_future is None else int(n_future)
        self.dt_s = float(dt_s)
        self.integration = integration
        self.batch_stage1 = batch_stage1
        if not 1 <= int(n_images) <= MAX_IMAGES:
            raise ValueError(f"n_images must be 1..{MAX_IMAGES}, got {n_images}")
        if int(n_samples) < 1:
            raise ValueError(f"n_samples must be >= 1, got {n_samples}")
        if constrain not in CONSTRAINS:
            raise ValueError(f"unknown constrain {constrain!r}; choose one of {CONSTRAINS}")
        self.constrain = constrain
        self.decoding_temperature = float(decoding_temperature)
        self.n_images = int(n_images)
        self.n_samples = int(n_samples)
        self.sample_temperature = float(sample_temperature)
        self.sample_stage1 = bool(sample_stage1) and self.n_samples > 1
        self.answer_format = AnswerFormat(self.n_future, pair_brackets=self.spec.answer_brackets) \
            if constrain == "answer" else None

    # --- requests -------------------------------------------------------------------------------
    def _history(self, motion) -> list[tuple[float, float]]:
        """The past pairs the prompts show (the method's last n_past), as the parser compares them."""
        return history_pairs(motion)[-self.spec.n_past:]

    def _values(self, motion, prev_intent, detections) -> dict:
        return {"history": history_text(self._history(motion), motion),
                "detections": detections_text(detections, motion.speed_mps),
                "n_future": self.n_future, "dt_s": f"{self.dt_s:g}", "horizon_s": f"{self.n_future * self.dt_s:g}",
                "previous_intent": prev_intent or "none stated"}

    def images_for(self, item: "PlanItem") -> tuple[tuple, str | None]:
        """The images a request carries, oldest first, and a note when fewer than asked are sent."""
        if not self.backbone.uses_images:
            return (), None
        current = item.frame.image_rgb
        want = min(self.n_images, len(item.history_images) + 1)
        if want <= 1:
            return (current,), None
        cap = int(getattr(self.backbone, "max_images", 1))
        if cap < want:
            return (current,), (f"{self.backbone.name} takes {cap} image per request: sent the current frame only "
                                f"instead of {want}")
        images = [*item.history_images[len(item.history_images) - (want - 1):], current]
        return tuple(cap_long_side(im, MULTI_IMAGE_LONG_SIDE_PX) for im in images), None

    def _request(self, key: str, stage: str, item: "PlanItem", values: dict,
                 temperature: float = 0.0) -> GenerationRequest:
        speeds, curvs = past_steps(item.motion)
        images, _ = self.images_for(item)
        user = self.prompts.render(key, **values).rstrip()
        if len(images) > 1:
            user = MULTI_IMAGE_NOTE.format(n=len(images), dt_s=f"{self.dt_s:g}") + "\n\n" + user
        return GenerationRequest(
            user=user, system=self.prompts.render("system", **values),
            images=images,
            temperature=temperature, max_new_tokens=self.max_new_tokens,
            answer_format=self.answer_format if stage == TRAJECTORY else None,
            context={"stage": stage, "n_future": self.n_future, "dt_s": self.dt_s,
                     "past_speed_mps": speeds, "past_curvature_per_m": curvs})

    def _generate(self, requests: list[GenerationRequest], cancel) -> list:
        check_cancel(cancel)
        gens = self.backbone.generate(requests, cancel=cancel)
        if len(gens) != len(requests):
            raise BackboneError(f"{self.backbone.name} returned {len(gens)} answers for {len(requests)} requests")
        check_cancel(cancel)
        return gens

    def _stage(self, request: GenerationRequest, gen) -> StageOutput:
        """The one place a backbone's answer enters a result, so the one place it is cut to size and
        loses the special tokens that would break the prompts it goes into."""
        text, cut_from = gen.text, None
        if len(text) > MAX_OUTPUT_CHARS:
            text, cut_from = text[:MAX_OUTPUT_CHARS], len(text)
        text, removed = remove_special_tokens(text, self.backbone.special_tokens)
        return StageOutput(request.user, text, gen.seconds, request.system, gen.prompt_tokens,
                           gen.completion_tokens, gen.finish_reason, cut_from_chars=cut_from, removed_tokens=removed)

    def _edited(self, text: str) -> StageOutput:
        """A stage-1 text the user gave, without the backbone's special tokens (as the model's answers)."""
        text, removed = remove_special_tokens(str(text), self.backbone.special_tokens)
        return StageOutput("", text, 0.0, edited=True, removed_tokens=removed)

    # --- stages -----------------------------------------------------------------------------------
    def _reasoning(self, items: Sequence["PlanItem"], base: list[dict], n_chains: int, cancel,
                   on_stage) -> list[list[dict[str, StageOutput]]]:
        """The method's stages before the trajectory, per item and chain: an item's given `stage1`
        texts, else the backbone's answers (one batch of all questions, or one batch per step of a
        chain, each prompt filled with the answers before it)."""
        reasoning = self.spec.reasoning
        names = [st.name for st in reasoning]
        n_chains = n_chains if reasoning else 1
        temp = self.sample_temperature if n_chains > 1 else self.decoding_temperature
        chains: list[list[dict[str, StageOutput]]] = []
        asked: list[tuple[int, int]] = []  # (item, chain) that the backbone answers
        for i, it in enumerate(items):
            if it.stage1 is None:
                chains.append([{} for _ in range(n_chains)])
                asked += [(i, k) for k in range(n_chains)]
                continue
            if not reasoning:
                raise ValueError(f"method {self.method!r} has no stage 1; drop stage1= or use method='openemma'")
            missing = [name for name in names if name not in it.stage1]
            if missing:
                raise ValueError(f"stage1 texts lack {missing}; give all of {names}")
            chains.append([{name: self._edited(it.stage1[name]) for name in names}])
        steps: list[tuple[StageSpec, ...]] = [(st,) for st in reasoning] if self.spec.chained else [reasoning]
        for step in steps:
            batch = [(i, k, self._request(st.prompt_key(bool(items[i].prev_intent)), st.name, items[i],
                                          {**base[i], **_answers(chains[i][k])}, temp))
                     for i, k in asked for st in step]
            gens = self._generate_stage1([r for _, _, r in batch], cancel) if batch else []
            for (i, k, r), g in zip(batch, gens):
                chains[i][k][r.context["stage"]] = self._stage(r, g)
            if on_stage:
                for chain in chains:
                    for st in step:
                        on_stage(st.name, chain[0][st.name])
        return chains

    def run_stage1(self, frame, motion, prev_intent: str | None = None, detections=None,
                   cancel: threading.Event | None = None) -> dict[str, StageOutput]:
        """The method's stages before the trajectory for one keyframe (OpenEMMA's three questions as one
        batch, or one by one with batch_stage1=False; LightEMMA's chain in order)."""
        item = PlanItem(frame, motion, prev_intent, detections)
        return self._reasoning([item], [self._values(motion, prev_intent, detections)], 1, cancel, None)[0][0]

    def _generate_stage1(self, requests: list[GenerationRequest], cancel) -> list:
        if self.batch_stage1:
            return self._generate(requests, cancel)
        return [g for r in requests for g in self._generate([r], cancel)]

    def plan(self, frame, motion, prev_intent: str | None = None, detections=None,
             stage1: Mapping[str, str] | None = None, cancel: threading.Event | None = None,
             on_stage: Callable[[str, StageOutput], None] | None = None, history_images: Sequence = ()) -> PlanResult:
        """Plan one keyframe.

        frame: has `image_rgb` (a Frame); motion: its EgoMotion; prev_intent: the previous keyframe's
        `intent`; detections: boxes or text for the {detections} placeholder. stage1: user-edited
        texts for the method's stages before the trajectory (`spec.reasoning`), which are then not
        run ("run stage 2 only"). cancel: set it from another thread to stop; `Cancelled` is raised.
        on_stage(name, output) is called as each stage finishes. history_images: past keyframes'
        images, oldest first, used when n_images > 1.
        """
        item = PlanItem(frame, motion, prev_intent, detections, stage1, history_images)
        return self.plan_batch([item], cancel, on_stage)[0]

    def plan_batch(self, items: Sequence["PlanItem"], cancel: threading.Event | None = None,
                   on_stage: Callable[[str, StageOutput], None] | None = None) -> list[PlanResult]:
        """Plan several keyframes with one `generate` per step (the batching across samples of an
        evaluation): the reasoning stages of every item (and chain), batched or step by step as the
        method chains them, then every trajectory request, then the retries of the items with no
        complete answer. Results come back in item order."""
        t0 = time.perf_counter()
        base = [self._values(it.motion, it.prev_intent, it.detections) for it in items]
        chains = self._reasoning(items, base, self.n_samples if self.sample_stage1 else 1, cancel, on_stage)
        key = self.spec.stages[-1].key

        def values(i: int, k: int) -> dict:
            return {**base[i], **_answers(chains[i][min(k, len(chains[i]) - 1)])}

        histories = [self._history(it.motion) for it in items]
        attempts: list[list[tuple[StageOutput, ParseResult]]] = [[] for _ in items]
        pending = list(range(len(items)))
        for attempt in range(self.retries + 1):
            if attempt == 0 and self.n_samples > 1:
                wanted = [(i, k, self.sample_temperature) for i in pending for k in range(self.n_samples)]
            else:
                wanted = [(i, 0, self.decoding_temperature if attempt == 0 else self.retry_temperature) for i in pending]
            requests = [self._request(key, TRAJECTORY, items[i], values(i, k), temp) for i, k, temp in wanted]
            for (i, _, _), request, gen in zip(wanted, requests, self._generate(requests, cancel)):
                out = self._stage(request, gen)
                parsed = parse_speed_curvature(out.output, history=histories[i], n_future=self.n_future)
                out.status, out.message = parsed.status, parsed.message
                attempts[i].append((out, parsed))
            pending = [i for i in pending if not any(p.status == "complete" for _, p in attempts[i])]
            if not pending:
                break
        return [self._result(items[i], chains[i], attempts[i], on_stage, t0) for i in range(len(items))]

    def _result(self, item: "PlanItem", chains: list[dict[str, StageOutput]],
                attempts: list[tuple[StageOutput, ParseResult]], on_stage, t0: float) -> PlanResult:
        best_out, best = max(attempts, key=lambda a: (_RANK[a[1].status], len(a[1].pairs)))
        stages = {**chains[0], TRAJECTORY: best_out}
        if on_stage:
            on_stage(TRAJECTORY, best_out)
        pairs, status, message = list(best.pairs), best.status, best.message
        complete = [p.pairs for _, p in attempts if p.status == "complete"]
        samples_xy, spread = [], {}
        if self.n_samples > 1 and complete:
            arr = np.asarray(complete, float)  # (samples, n_future, 2)
            pairs = [tuple(map(float, row)) for row in np.median(arr, axis=0)]
            samples_xy = [integrate(a[:, 0], a[:, 1], self.dt_s, method=self.integration) for a in arr]
            xy = np.stack(samples_xy)
            spread = {"speed_mps": arr[:, :, 0].std(axis=0), "curvature_per_m": arr[:, :, 1].std(axis=0),
                      "xy_m": np.sqrt(xy.var(axis=0).sum(axis=1))}
            status, message = "complete", f"per-step median of {len(complete)} of {self.n_samples} sampled answers"
        if pairs:
            speeds, curvs = zip(*pairs)
            trajectory = integrate(speeds, curvs, self.dt_s, method=self.integration)
        else:
            trajectory = np.zeros((0, 2))
        intent = chains[0]["driving_intent"].output.strip() if "driving_intent" in chains[0] else None
        _, note = self.images_for(item)
        notes = ([note] if note else []) + _cut_notes(chains, attempts) + _removed_notes(chains, attempts)
        return PlanResult(self.method, self.backbone.name, self.prompts.hash, stages, pairs, status, message,
                          trajectory, intent, max(0, len(attempts) - self.n_samples), [a for a, _ in attempts],
                          time.perf_counter() - t0, samples=[list(map(tuple, c)) for c in complete],
                          samples_xy=samples_xy, spread=spread, notes=notes,
                          stage1_chains=chains[1:], n_images=len(self.images_for(item)[0]),
                          n_future=self.n_future, convention=self.spec.convention,
                          implausible=best.implausible if self.n_samples == 1 else ())


def _answers(chain: dict[str, StageOutput]) -> dict[str, str]:
    """The answers so far, as the placeholders of the prompts after them."""
    return {name: out.output.strip() or "(no answer)" for name, out in chain.items()}


def _named(chains: list[dict[str, StageOutput]],
           attempts: list[tuple[StageOutput, ParseResult]]) -> list[tuple[str, StageOutput]]:
    """Every answer of a plan with the name its notes give it."""
    named = [(name if k == 0 else f"{name} (chain {k + 1})", out)
             for k, chain in enumerate(chains) for name, out in chain.items()]
    return named + [(TRAJECTORY if len(attempts) == 1 else f"{TRAJECTORY} (answer {j} of {len(attempts)})", out)
                    for j, (out, _) in enumerate(attempts, 1)]


def _cut_notes(chains: list[dict[str, StageOutput]], attempts: list[tuple[StageOutput, ParseResult]]) -> list[str]:
    """A note for every answer of a plan that arrived longer than MAX_OUTPUT_CHARS and was cut."""
    return [f"stage {name} answer cut from {out.cut_from_chars:,} to {MAX_OUTPUT_CHARS:,} characters"
            for name, out in _named(chains, attempts) if out.cut_from_chars]


def _removed_notes(chains: list[dict[str, StageOutput]],
                   attempts: list[tuple[StageOutput, ParseResult]]) -> list[str]:
    """A note for every answer (or edited text) that had the backbone's special tokens taken out."""
    notes = []
    for name, out in _named(chains, attempts):
        if out.removed_tokens:
            n = sum(out.removed_tokens.values())
            counts = ", ".join(f"{token} x{count}" for token, count in out.removed_tokens.items())
            what = "edited text" if out.edited else "answer"
            notes.append(f"stage {name} {what}: {n} special token{'s' * (n != 1)} of the model removed ({counts}), "
                         f"so that no later prompt carries them.")
    return notes
