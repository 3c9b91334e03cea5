"""The OpenEMMA planner: `Planner` (pipeline), its inputs and outputs (types), the texts that fill
the prompts (values), the images it sends (images), and the run settings around it (settings)."""
from openemma.planner.pipeline import METHODS, Method, Planner
from openemma.planner.types import PlanItem, PlanResult, StageOutput
from openemma.planner.values import detections_text, history_pairs, history_text, past_steps

__all__ = ["METHODS", "Method", "PlanItem", "PlanResult", "Planner", "StageOutput", "detections_text", "history_pairs",
           "history_text", "past_steps"]
