"""A batch's repeated images through the vision encoder once (OpenEMMA's three stage-1 questions show one
keyframe's image each).

Qwen2-VL, Qwen2.5-VL and LLaVA-NeXT take precomputed image features as `mm_encoder_outputs`
(`encode_images_once`); Mllama feeds images through cross-attention and takes no such input, so hooks on its
vision model encode each distinct request's images once (`RequestImagesOnce`). Which models take
`mm_encoder_outputs` is asked of transformers' own test (`takes_encoder_outputs`, the one use of a
transformers internal; tests/test_image_dedup.py checks it still answers).
"""
from __future__ import annotations

import hashlib
import threading
from contextlib import contextmanager

import torch
from transformers.modeling_outputs import BaseModelOutputWithPooling

from openemma.backbones.base import to_pil


def takes_encoder_outputs(model) -> bool:
    """Whether `generate` passes `mm_encoder_outputs` on to `model` rather than encoding its images again:
    transformers 5's `GenerationMixin._supports_mm_encoder_outputs`, the test `generate` itself makes."""
    return bool(model._supports_mm_encoder_outputs())


def image_key(image) -> bytes:
    """What tells two images apart: their size and a digest of their pixels (the planner's requests of one keyframe
    may carry equal images in distinct arrays, e.g. each resized anew)."""
    pil = to_pil(image)
    return repr(pil.size).encode() + hashlib.blake2b(pil.tobytes(), digest_size=16).digest()


class RequestImagesOnce:
    """Hooks on a vision model called with one row per request (Mllama's): inside `batch(keys)`, on the calling
    thread, it encodes only the first request of each distinct `keys` entry, and its output's rows are copied
    back to every request (the same features the whole batch would give). Other threads pass untouched."""

    def __init__(self, tower: torch.nn.Module):
        self._local = threading.local()
        tower.register_forward_pre_hook(self._before, with_kwargs=True)
        tower.register_forward_hook(self._after)

    @contextmanager
    def batch(self, keys: list):
        first: dict = {}
        rows = [first.setdefault(k, len(first)) for k in keys]  # each request's row among the distinct ones
        unique = [keys.index(k) for k in first]
        self._local.plan = (unique, rows) if len(unique) < len(keys) else None
        try:
            yield
        finally:
            self._local.plan = self._local.expand = None

    def _before(self, module, args, kwargs):
        plan = getattr(self._local, "plan", None)
        pixels = kwargs.get("pixel_values")
        if plan is None or args or pixels is None or len(pixels) != len(plan[1]):
            return None
        unique, rows = plan
        self._local.expand = rows
        return args, {k: v[unique] if torch.is_tensor(v) and len(v) == len(rows) else v for k, v in kwargs.items()}

    def _after(self, module, args, output):
        rows = getattr(self._local, "expand", None)
        if rows is None:
            return None
        self._local.expand = None
        output.last_hidden_state = output.last_hidden_state[rows]
        return output


def encode_images_once(model, inputs: dict, keys: list[bytes]) -> dict | None:
    """`model`'s `mm_encoder_outputs` for a batch that repeats an image (`keys`: one per image, in prompt order): each
    distinct image through the vision encoder once, its features given to every request that shows it. None
    where nothing repeats or the model or its pixel layout takes no precomputed features."""
    if len(set(keys)) == len(keys) or "pixel_values" not in inputs or not takes_encoder_outputs(model):
        return None
    first: dict[bytes, int] = {}  # each distinct image's first place in the batch
    for i, key in enumerate(keys):
        first.setdefault(key, i)
    unique = list(first.values())
    pixels = inputs["pixel_values"]
    if "image_grid_thw" in inputs and len(inputs["image_grid_thw"]) == len(keys):  # Qwen: all patches as rows
        grid = inputs["image_grid_thw"]
        rows = torch.split(pixels, grid.prod(-1).tolist())
        encoder_inputs = {"pixel_values": torch.cat([rows[i] for i in unique]), "image_grid_thw": grid[unique]}
    elif "image_sizes" in inputs and len(pixels) == len(keys):  # LLaVA-NeXT: one entry per image
        encoder_inputs = {"pixel_values": pixels[unique], "image_sizes": inputs["image_sizes"][unique]}
    else:
        return None
    features = dict(zip(first, model.get_image_features(**encoder_inputs, return_dict=True).pooler_output))
    return {"image": BaseModelOutputWithPooling(pooler_output=tuple(features[k] for k in keys))}
