"""One protocol, several MLLM backends: transformers, OpenAI-compatible servers, and the kinematic baseline."""
from openemma.backbones.base import Backbone, BackboneError, Cancelled, Generation, GenerationRequest, ModelNotFound
from openemma.backbones.registry import BACKBONES, BackboneInfo, list_backbones, load_backbone

__all__ = ["BACKBONES", "Backbone", "BackboneError", "BackboneInfo", "Cancelled", "Generation", "GenerationRequest",
           "ModelNotFound", "list_backbones", "load_backbone"]
