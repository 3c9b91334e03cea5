"""The one protocol every MLLM backend implements: a batch of requests in, one Generation each out."""
from __future__ import annotations

import abc
import threading
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np


class BackboneError(RuntimeError):
    """A backbone that cannot load or answer; the message says what to do about it."""


class Cancelled(Exception):
    """Raised when a caller's cancel event is set during generation or planning."""


@dataclass
class GenerationRequest:
    """One conversation turn: system text, user text and images (HxWx3 uint8 arrays or PIL images).

    `context` carries structured data beside the text (the planner puts the stage name and the ego
    motion history there); model backends ignore it, the kinematic backbone reads it.
    `temperature` 0 means greedy decoding; `max_new_tokens` None means the backbone's default.
    """
    user: str
    system: str = ""
    images: Sequence[Any] = ()
    temperature: float = 0.0
    max_new_tokens: int | None = None
    context: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class Generation:
    """A backbone's answer. `seconds` is the wall time of the call that produced it (shared by a batch)."""
    text: str
    seconds: float
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    finish_reason: str | None = None  # "stop", "length", or what the server said


class Backbone(abc.ABC):
    """A multimodal model behind `generate`; `close()` gives its memory back (GPU memory included)."""
    name: str = "backbone"
    uses_images: bool = True  # False: callers need not decode images for it
    max_images: int = 1  # images one request may carry (the planner sends fewer, with a note, beyond it)

    @abc.abstractmethod
    def generate(self, requests: Sequence[GenerationRequest],
                 cancel: threading.Event | None = None) -> list[Generation]:
        """Answer every request, in order. Raises Cancelled when `cancel` is set, BackboneError on failure."""

    def close(self) -> None:
        """Free the model; the default has nothing to free."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


def to_pil(image):
    """A PIL RGB image from an HxWx3 uint8 array or a PIL image, with a clear error otherwise."""
    from PIL import Image
    if isinstance(image, Image.Image):
        return image.convert("RGB") if image.mode != "RGB" else image
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise BackboneError(f"images must be HxWx3 uint8 arrays or PIL images, got {arr.dtype} array of shape {arr.shape}")
    return Image.fromarray(arr)


def check_cancel(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise Cancelled("cancelled")
