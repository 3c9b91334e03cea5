"""The backbones a user can pick by name, what each needs, and `load_backbone`.

Backends import lazily: the kinematic default never imports torch or transformers.
"""
from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any, Mapping

from openemma.backbones.base import Backbone, BackboneError
from openemma.backbones.memory import GB, needed_bytes


@dataclass(frozen=True)
class BackboneInfo:
    key: str
    display_name: str
    backend: str  # "kinematic", "transformers" or "openai-compatible"
    needs: str
    gpu_memory_gb: float | None  # rough, bf16 weights plus activations; None: no local GPU needed
    defaults: Mapping[str, Any] = field(default_factory=dict)


def _hf(key: str, display: str, hub_id: str, params_b: float, gated: bool = False) -> BackboneInfo:
    bf16, q4 = (needed_bytes(int(params_b * 1e9), p) / GB for p in ("bfloat16", "4bit"))
    needs = (f"weights {hub_id} in the Hugging Face cache or a local folder"
             + ("; gated: accept the license on the hub first" if gated else "")
             + f"; a GPU with about {bf16:.0f} GB (about {q4:.0f} GB quantized to 4 bits)")
    return BackboneInfo(key, display, "transformers", needs, round(bf16), {"model": hub_id})


BACKBONES: dict[str, BackboneInfo] = {b.key: b for b in (
    BackboneInfo("kinematic", "Kinematic baseline (constant speed and curvature)", "kinematic",
                 "nothing: no model, no GPU", None),
    _hf("qwen2-vl-7b", "Qwen2-VL-7B-Instruct", "Qwen/Qwen2-VL-7B-Instruct", 8.3),
    _hf("qwen2.5-vl-7b", "Qwen2.5-VL-7B-Instruct", "Qwen/Qwen2.5-VL-7B-Instruct", 8.3),
    _hf("llava-1.6-mistral-7b", "LLaVA-1.6 (Mistral-7B)", "llava-hf/llava-v1.6-mistral-7b-hf", 7.6),
    _hf("llama-3.2-11b-vision", "Llama-3.2-11B-Vision-Instruct", "meta-llama/Llama-3.2-11B-Vision-Instruct", 10.7,
        gated=True),
    BackboneInfo("gpt-4o", "GPT-4o (OpenAI API)", "openai-compatible",
                 "an OpenAI API key in $OPENAI_API_KEY and network access", None,
                 {"model": "gpt-4o", "api_key_env": "OPENAI_API_KEY"}),
    BackboneInfo("transformers", "Any transformers image-text-to-text model", "transformers",
                 "model=<hub id in the local cache or a local directory>; a GPU sized for it", None),
    BackboneInfo("openai-compatible", "Any OpenAI-compatible server (vLLM, SGLang, Ollama)", "openai-compatible",
                 "model=<served name>, base_url=http://host:port/v1; a key in $OPENAI_API_KEY if the server wants one",
                 None),
)}


GENERIC = ("transformers", "openai-compatible")  # named after their model, not their key


def list_backbones() -> list[BackboneInfo]:
    return list(BACKBONES.values())


def _backend_class(backend: str) -> type[Backbone]:
    if backend == "kinematic":
        from openemma.backbones.kinematic import KinematicBackbone
        return KinematicBackbone
    if backend == "transformers":
        from openemma.backbones.transformers_backend import TransformersBackbone
        return TransformersBackbone
    from openemma.backbones.openai_backend import OpenAICompatibleBackbone
    return OpenAICompatibleBackbone


def load_backbone(name: str = "kinematic", **options) -> Backbone:
    """Load a backbone by registry key; `options` override its defaults (see each backend's __init__)."""
    info = BACKBONES.get(name)
    if info is None:
        raise BackboneError(f"unknown backbone {name!r}; choose one of {list(BACKBONES)}")
    cls = _backend_class(info.backend)
    params = inspect.signature(cls.__init__).parameters
    accepted = [p for p in params if p != "self"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise BackboneError(f"backbone {name!r} does not take {unknown}; its options are {accepted}")
    opts = {**info.defaults, **options}
    if "model" in params and params["model"].default is inspect.Parameter.empty and "model" not in opts:
        raise BackboneError(f"backbone {name!r} needs model=<hub id or local directory>")
    if name == "openai-compatible" and not opts.get("base_url"):
        raise BackboneError("backbone 'openai-compatible' needs base_url='http://host:port/v1' (use 'gpt-4o' for OpenAI)")
    if name not in GENERIC:
        opts.setdefault("name", name)
    return cls(**opts)
