"""The one protocol every MLLM backend implements: a batch of requests in, one Generation each out."""
from __future__ import annotations

import abc
import re
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np


class BackboneError(RuntimeError):
    """A backbone that cannot load or answer; the message says what to do about it."""


class ModelNotFound(BackboneError):
    """A model that is neither a local directory nor in the local Hugging Face cache; `model` is the hub id
    (so that an app can say how to get it in its own terms, the message says it in the library's)."""

    def __init__(self, model: str, message: str, download: str = "", licence_url: str = ""):
        super().__init__(message)
        self.model, self.download, self.licence_url = model, download, licence_url  # "": none known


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


# The chat and vision markers of the common open model families, for a backbone whose tokenizer is unknown (an
# API server): any <|...|> (Qwen, Llama 3, Phi), DeepSeek's <｜...｜>, Llama 2 / Mistral / LLaVA's <s> </s> <unk>
# <pad> [INST] [/INST] <<SYS>> <</SYS>> <image>, Pixtral's [IMG] [IMG_BREAK] [IMG_END], Gemma's <bos> <eos>
# <start_of_turn> <end_of_turn> <start_of_image> <end_of_image> <image_soft_token>, InternVL's <img> </img>
# <IMG_CONTEXT>, and <video> / <audio>. Ordinary answers about driving never contain them; a server that finds one
# of its image markers in a prompt's text refuses the request (HTTP 400, "Found 32 <|image_pad|> tokens and 1
# images").
COMMON_SPECIAL_TOKENS = re.compile(
    r"<\|[^|<>\s]{1,40}\|>|<｜[^｜<>\s]{1,40}｜>|</?s>|<unk>|<pad>|\[/?INST\]|<</?SYS>>|<image>|<video>|<audio>"
    r"|\[IMG(?:_BREAK|_END)?\]|<bos>|<eos>|<(?:start|end)_of_(?:turn|image)>|<image_soft_token>|</?img>|<IMG_CONTEXT>")


def special_tokens_pattern(tokens) -> re.Pattern | None:
    """A pattern matching exactly these token strings (longest first, so <|im_end|> wins over a prefix)."""
    tokens = sorted({t for t in tokens if t}, key=len, reverse=True)
    return re.compile("|".join(map(re.escape, tokens))) if tokens else None


def remove_special_tokens(text: str, pattern: re.Pattern | None) -> tuple[str, dict[str, int]]:
    """`text` without the tokens `pattern` matches, and how many of each were removed.

    A run of tokens and the spaces around it becomes one space inside a line, so words and numbers on
    either side stay apart ("5.0<|im_end|>6" is "5.0 6", not 5.06), and nothing at a line's ends."""
    if pattern is None or not text:
        return text, {}
    found = Counter(pattern.findall(text))
    if not found:
        return text, {}
    run = re.compile(rf"[ \t]*(?:{pattern.pattern})(?:[ \t]*(?:{pattern.pattern}))*[ \t]*")

    def gap(m: re.Match) -> str:
        inner = 0 < m.start() and m.end() < len(text) and "\n" not in (text[m.start() - 1], text[m.end()])
        return " " if inner else ""
    return run.sub(gap, text), dict(found)


class Backbone(abc.ABC):
    """A multimodal model behind `generate`; `close()` gives its memory back (GPU memory included)."""
    name: str = "backbone"
    uses_images: bool = True  # False: callers need not decode images for it
    max_images: int = 1  # images one request may carry (the planner sends fewer, with a note, beyond it)
    # the model's own special tokens as they appear in text, removed from answers before they are reused in a
    # prompt; the common families' markers unless the backbone knows its tokenizer's exact set
    special_tokens: re.Pattern | None = COMMON_SPECIAL_TOKENS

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
