"""The planning methods: which requests a plan sends and in what order, how far it predicts, and
the scoring convention its plans are meant for.

- "openemma": three independent questions (scene, critical objects, intent) in one batch, then
  10 pairs (5 s) given their answers; scored in "stp3", as the OpenEMMA paper's Table 1.
- "zero-shot": the 10 pairs alone.
- "lightemma": LightEMMA's chain: the scene, then the intent given the scene, then 6 pairs (3 s)
  given both, each request waiting for the answer before it; 3 s of history; scored in
  metrics' "lightemma" convention.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

Method = Literal["openemma", "zero-shot", "lightemma"]
METHODS: tuple[Method, ...] = get_args(Method)
TRAJECTORY = "trajectory"


@dataclass(frozen=True)
class StageSpec:
    """One request of a plan: its name in `PlanResult.stages` (and as a placeholder) and its prompt."""
    name: str
    key: str  # a PromptSet key
    carried_key: str | None = None  # the prompt sent instead when a previous intent is carried

    def prompt_key(self, carried: bool) -> str:
        return self.carried_key if carried and self.carried_key else self.key


@dataclass(frozen=True)
class MethodSpec:
    """A planning recipe; its last stage is always the trajectory."""
    name: Method
    stages: tuple[StageSpec, ...]  # in order
    chained: bool  # the stages before the trajectory: one after another (each given the answers before it) or one batch
    n_future: int  # pairs predicted, dt_s apart
    n_past: int  # history pairs shown at most (fewer at a scene's start)
    convention: str  # an openemma.metrics convention name
    answer_brackets: str = "[]"  # how its final prompt writes a pair ("[]": [v, k]; "()": (v, k)), kept when constrained

    @property
    def reasoning(self) -> tuple[StageSpec, ...]:
        """The stages before the trajectory (the inspector's and `plan(stage1=...)`'s stage 1)."""
        return self.stages[:-1]


METHOD_SPECS: dict[Method, MethodSpec] = {s.name: s for s in (
    MethodSpec("openemma", (StageSpec("scene_description", "scene_description"),
                            StageSpec("critical_objects", "critical_objects"),
                            StageSpec("driving_intent", "driving_intent", carried_key="driving_intent_update"),
                            StageSpec(TRAJECTORY, "trajectory")),
               chained=False, n_future=10, n_past=10, convention="stp3"),
    MethodSpec("zero-shot", (StageSpec(TRAJECTORY, "zero_shot"),), chained=False, n_future=10, n_past=10,
               convention="stp3"),
    MethodSpec("lightemma", (StageSpec("scene_description", "lightemma_scene"),
                             StageSpec("driving_intent", "lightemma_intent"),
                             StageSpec(TRAJECTORY, "lightemma_waypoints")),
               chained=True, n_future=6, n_past=6, convention="lightemma", answer_brackets="()"),
)}
