"""One protocol, several MLLM backends: transformers, OpenAI-compatible servers, and the kinematic baseline."""
from openemma.backbones.base import (
    CONSTRAINS,
    AnswerFormat,
    Backbone,
    BackboneError,
    Cancelled,
    Constrain,
    Generation,
    GenerationRequest,
    ModelNotFound,
)
from openemma.backbones.registry import BACKBONES, BackboneInfo, list_backbones, load_backbone

__all__ = ["BACKBONES", "CONSTRAINS", "AnswerFormat", "Backbone", "BackboneError", "BackboneInfo", "Cancelled",
           "Constrain", "Generation", "GenerationRequest", "ModelNotFound", "list_backbones", "load_backbone"]
