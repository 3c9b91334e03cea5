"""The one protocol every MLLM backend implements: a batch of requests in, one Generation each out."""
from __future__ import annotations

import abc
import json
import re
import threading
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping, Sequence, get_args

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


Constrain = Literal["off", "answer"]
CONSTRAINS: tuple[Constrain, ...] = get_args(Constrain)
ANSWER_MARKER = "Final answer:"  # what the prompts ask for and openemma.parsing reads the answer after


@dataclass(frozen=True)
class AnswerFormat:
    """The answer a constrained final call must end with: the marker, then exactly `n_future` (speed m/s,
    curvature 1/m) pairs inside the bounds, written as the prompts ask and openemma.parsing reads them.

    Speeds are written with at most 2 decimals, curvatures with at most 4 (bounded text, so that a grammar
    knows the answer's longest length and can leave room for it). `pair_brackets` "[]" writes `[5.0, 0.01]`,
    "()" writes `(5.0, 0.01)` (LightEMMA's prompt asks for tuples)."""
    n_future: int
    max_speed_mps: int = 60  # speeds 0..max_speed_mps; an integer 1..99
    max_abs_curvature_per_m: float = 0.5  # one decimal digit: 0.1..0.9
    pair_brackets: str = "[]"
    marker: str = ANSWER_MARKER

    def __post_init__(self):
        if int(self.n_future) < 1:
            raise ValueError(f"n_future must be at least 1, got {self.n_future}")
        if not (isinstance(self.max_speed_mps, int) and 1 <= self.max_speed_mps <= 99):
            raise ValueError(f"max_speed_mps must be an integer 1..99, got {self.max_speed_mps!r}")
        tenths = round(self.max_abs_curvature_per_m * 10)
        if not (1 <= tenths <= 9 and abs(tenths / 10 - self.max_abs_curvature_per_m) < 1e-12):
            raise ValueError(f"max_abs_curvature_per_m must be one of 0.1..0.9, got {self.max_abs_curvature_per_m!r}")
        if self.pair_brackets not in ("[]", "()"):
            raise ValueError(f"pair_brackets must be '[]' or '()', got {self.pair_brackets!r}")

    def answer_text(self, pairs: Sequence[Sequence[float]]) -> str:
        """The answer line for these pairs: `Final answer: [[5.0, 0.01], ...]`."""
        o, c = self.pair_brackets
        return f"{self.marker} [" + ", ".join(f"{o}{float(s)!r}, {float(k)!r}{c}" for s, k in pairs) + "]"

    def answer_ebnf(self) -> str:
        """An EBNF grammar (xgrammar's dialect) of the marker and exactly n_future bounded pairs."""
        o, c = (f'"{b}"' for b in self.pair_brackets)
        top, tenths = self.max_speed_mps, round(self.max_abs_curvature_per_m * 10)
        below = ['[0-9]'] if top >= 10 else [f'[0-{top - 1}]']  # integers 0..top-1, no leading zeros
        if top // 10 >= 2:
            below.append(f'[1-{top // 10 - 1}][0-9]')
        if top >= 10 and top % 10:
            below.append(f'"{top // 10}"[0-{top % 10 - 1}]')
        pairs = " ".join(["pair"] + ['", " pair'] * (self.n_future - 1))
        return "\n".join([
            f'answer ::= "{self.marker} [" {pairs} "]"',
            f'pair ::= {o} speed ", " curvature {c}',
            f'speed ::= ({" | ".join(below)}) ("." [0-9] [0-9]?)? | "{top}" (".0" "0"?)?',
            f'curvature ::= "-"? ("0" ("." [0-{tenths - 1}] [0-9]{{0,3}})? | "0.{tenths}" "0"{{0,3}})',
        ])

    def max_answer_chars(self) -> int:
        """The longest answer the grammar allows, in characters (one token writes at least one)."""
        pair = 2 + len(str(self.max_speed_mps - 1)) + 3 + 2 + 7  # brackets, "59.99", ", ", "-0.4999"
        return len(self.marker) + 2 + self.n_future * pair + 2 * (self.n_future - 1) + 1

    def json_schema(self) -> dict:
        """A JSON schema (OpenAI structured outputs, strict) of free reasoning and then the pairs."""
        pair = {"type": "object", "additionalProperties": False, "required": ["speed_mps", "curvature_per_m"],
                "properties": {
                    "speed_mps": {"type": "number", "minimum": 0, "maximum": self.max_speed_mps},
                    "curvature_per_m": {"type": "number", "minimum": -self.max_abs_curvature_per_m,
                                        "maximum": self.max_abs_curvature_per_m}}}
        return {"type": "object", "additionalProperties": False, "required": ["reasoning", "trajectory"],
                "properties": {"reasoning": {"type": "string"},
                               "trajectory": {"type": "array", "items": pair,
                                              "minItems": self.n_future, "maxItems": self.n_future}}}

    def response_format(self) -> dict:
        """The `response_format` of an OpenAI-compatible chat request asking for `json_schema()`."""
        return {"type": "json_schema",
                "json_schema": {"name": f"trajectory_{self.n_future}", "strict": True, "schema": self.json_schema()}}

    def text_from_json(self, content: str) -> str | None:
        """A JSON answer of `json_schema()` as the text the parser reads (the reasoning, then the answer line),
        or None when it is not such JSON (a cut answer): the caller keeps what the server sent."""
        try:
            data = json.loads(content)
            pairs = [(float(p["speed_mps"]), float(p["curvature_per_m"])) for p in data["trajectory"]]
            reasoning = data.get("reasoning", "")
        except (ValueError, TypeError, KeyError, AttributeError):
            return None
        reasoning = reasoning.strip() if isinstance(reasoning, str) else ""
        return (reasoning + "\n" if reasoning else "") + self.answer_text(pairs)


@dataclass
class GenerationRequest:
    """One conversation turn: system text, user text and images (HxWx3 uint8 arrays or PIL images).

    `context` carries structured data beside the text (the planner puts the stage name and the ego
    motion history there); model backends ignore it, the kinematic backbone reads it.
    `temperature` 0 means greedy decoding; `max_new_tokens` None means the backbone's default.
    `answer_format`: the answer must end with these pairs (`--constrain answer`); None: free text.
    """
    user: str
    system: str = ""
    images: Sequence[Any] = ()
    temperature: float = 0.0
    max_new_tokens: int | None = None
    context: Mapping[str, Any] = field(default_factory=dict)
    answer_format: AnswerFormat | None = None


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
