"""The planner: `Planner` (pipeline), the methods it runs (methods), its inputs and outputs (types),
the texts that fill the prompts (values), the images it sends (images), and the run settings
around it (settings)."""
from openemma.planner.methods import METHOD_SPECS, METHODS, Method, MethodSpec, StageSpec
from openemma.planner.pipeline import Planner
from openemma.planner.types import PlanItem, PlanResult, StageOutput
from openemma.planner.values import detections_text, history_pairs, history_text, past_steps

__all__ = ["METHODS", "METHOD_SPECS", "Method", "MethodSpec", "PlanItem", "PlanResult", "Planner", "StageOutput",
           "StageSpec", "detections_text", "history_pairs", "history_text", "past_steps"]
