"""Any image-text-to-text model that transformers can load, through one code path.

AutoProcessor + AutoModelForImageTextToText, the processor's own chat template, left padding for
batches, greedy decoding unless a request asks for a temperature. Hub ids are read from the local
Hugging Face cache only (no surprise 16 GB downloads); a missing model says how to get it.

A batch whose requests carry the same image (OpenEMMA's three stage-1 questions about one keyframe)
runs the vision encoder once per distinct image, not once per request (`image_dedup`): as
`mm_encoder_outputs`, transformers' own way in for precomputed image features (Qwen2-VL, Qwen2.5-VL,
LLaVA-NeXT), or, for Mllama (Llama-3.2-Vision), through hooks on its vision model.

A request with an `answer_format` (`--constrain answer`) runs with xgrammar as a logits processor
(`constrained`): its grammars are compiled once per format and kept with the backbone.
"""
from __future__ import annotations

import contextlib
import gc
import importlib.util
import re
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from transformers import (
    AutoModelForImageTextToText,
    AutoProcessor,
    LogitsProcessorList,
    StoppingCriteria,
    StoppingCriteriaList,
)

from openemma.backbones.base import (
    AnswerFormat,
    Backbone,
    BackboneError,
    Cancelled,
    Generation,
    GenerationRequest,
    ModelNotFound,
    check_cancel,
    special_tokens_pattern,
    to_pil,
)
from openemma.backbones.image_dedup import RequestImagesOnce, encode_images_once, image_key, takes_encoder_outputs
from openemma.backbones.memory import check_fits, count_parameters

_HUB_ID = re.compile(r"[\w.\-]+/[\w.\-]+")
_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
GATED_PREFIXES = ("meta-llama/",)
_SYSTEM_PROBE = "SYSTEM-ROLE-PROBE-7d1f"


def _hub_cli() -> tuple[str, str]:
    """The download and login commands of the installed huggingface_hub (its CLI was renamed in 1.0)."""
    import huggingface_hub
    major = int(huggingface_hub.__version__.split(".")[0])
    return ("hf download", "hf auth login") if major >= 1 else ("huggingface-cli download", "huggingface-cli login")


def missing_model_message(model: str, cache_dir: str | None = None) -> str:
    download, login = _hub_cli()
    gated = (f" It is gated: accept its license at https://huggingface.co/{model} and run `{login}` first."
             if model.startswith(GATED_PREFIXES) else "")
    where = f" in {cache_dir}" if cache_dir else " (HF_HOME / HF_HUB_CACHE)"
    return (f"model {model!r} is not in the local Hugging Face cache{where} and no local directory has that name. "
            f"Download it once with `{download} {model}`{' --cache-dir ' + cache_dir if cache_dir else ''}.{gated} "
            f"Or point at a model directory: load_backbone('transformers', model='/path/to/model') "
            f"(command line: --model /path/to/model).")


def resolve_model_dir(model: str, cache_dir: str | None = None, revision: str | None = None) -> Path:
    """A local directory with config.json, from a path or a hub id found in the local cache."""
    path = Path(model).expanduser()
    if path.is_dir():
        if not (path / "config.json").is_file():
            raise BackboneError(f"{path} is not a transformers model directory: it has no config.json")
        return path
    if not _HUB_ID.fullmatch(model):
        raise BackboneError(f"no model directory at {model!r} (and it is not a hub id like 'Qwen/Qwen2-VL-7B-Instruct')")
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError
    how = {"download": f"{_hub_cli()[0]} {model}" + (f" --cache-dir {cache_dir}" if cache_dir else ""),
           "licence_url": f"https://huggingface.co/{model}" if model.startswith(GATED_PREFIXES) else ""}
    try:
        snapshot = Path(snapshot_download(model, revision=revision, cache_dir=cache_dir, local_files_only=True))
    except (LocalEntryNotFoundError, FileNotFoundError):
        raise ModelNotFound(model, missing_model_message(model, cache_dir), **how) from None
    if not (snapshot / "config.json").is_file():
        raise ModelNotFound(model, missing_model_message(model, cache_dir) + f" (the cached snapshot {snapshot} is incomplete)", **how)
    return snapshot


class _CancelCriteria(StoppingCriteria):
    """Ends generation for the whole batch once the caller's cancel event is set."""

    def __init__(self, event: threading.Event):
        self.event = event

    def __call__(self, input_ids, scores, **kwargs):
        return torch.full((input_ids.shape[0],), self.event.is_set(), dtype=torch.bool, device=input_ids.device)


# Families trained on several images per turn; LLaVA-NeXT and Llama-3.2-Vision take one.
MULTI_IMAGE_FAMILIES = {"qwen2_vl": 10, "qwen2_5_vl": 10}


class TransformersBackbone(Backbone):
    def __init__(self, model: str, name: str | None = None, device: str = "auto", dtype: str = "auto",
                 quantization: str | None = None, max_new_tokens: int = 1024, batch_size: int = 8,
                 generate_kwargs: Mapping[str, Any] | None = None, check_memory: bool = True,
                 memory_budget_gb: float | None = None, cache_dir: str | None = None, revision: str | None = None):
        self.model_id = model
        self.name = name or model
        self.max_new_tokens = int(max_new_tokens)
        self.batch_size = max(1, int(batch_size))
        self.generate_kwargs = dict(generate_kwargs or {})
        self.device = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
        on_gpu = self.device.startswith("cuda")
        if quantization not in (None, "4bit", "8bit"):
            raise BackboneError(f"quantization must be None, '4bit' or '8bit', not {quantization!r}")
        if quantization and importlib.util.find_spec("bitsandbytes") is None:
            raise BackboneError(f"quantization={quantization!r} needs bitsandbytes: pip install bitsandbytes "
                                "(and a CUDA GPU)")
        if dtype == "auto":
            dtype = ("bfloat16" if torch.cuda.is_bf16_supported() else "float16") if on_gpu else "float32"
        if dtype not in _DTYPES:
            raise BackboneError(f"dtype must be 'auto' or one of {sorted(_DTYPES)}, not {dtype!r}")
        self.dtype = _DTYPES[dtype]

        path = resolve_model_dir(model, cache_dir, revision)
        n_params = count_parameters(path)
        if check_memory and n_params:
            check_fits(self.name, n_params, quantization or dtype, self.device, memory_budget_gb)
        kwargs: dict[str, Any] = {"dtype": self.dtype}
        if quantization:
            from transformers import BitsAndBytesConfig
            kwargs["quantization_config"] = (
                BitsAndBytesConfig(load_in_4bit=True, bnb_4bit_compute_dtype=self.dtype, bnb_4bit_quant_type="nf4")
                if quantization == "4bit" else BitsAndBytesConfig(load_in_8bit=True))
        if on_gpu and importlib.util.find_spec("accelerate") is not None:
            kwargs["device_map"] = "auto" if self.device == "cuda" else {"": self.device}
        try:
            self.processor = AutoProcessor.from_pretrained(path)
            self.model = AutoModelForImageTextToText.from_pretrained(path, **kwargs)
        except Exception as exc:  # transformers raises OSError, ValueError, KeyError... for bad directories
            raise BackboneError(f"could not load {model!r} from {path}: {type(exc).__name__}: {exc}") from exc
        if "device_map" not in kwargs:
            self.model.to(self.device)
        self.model.eval()
        self.n_params = n_params
        if getattr(self.processor, "chat_template", None) is None:
            self.close()
            raise BackboneError(f"{model!r} has no chat template in its processor: use an instruct/chat checkpoint")
        self._system_role = self._template_keeps_system()
        self.special_tokens = special_tokens_pattern(self._special_token_strings())
        self.max_images = MULTI_IMAGE_FAMILIES.get(getattr(self.model.config, "model_type", ""), 1)
        gen = self.model.generation_config
        eos = gen.eos_token_id
        self._eos = set(eos if isinstance(eos, (list, tuple)) else [] if eos is None else [eos])
        self._pad = gen.pad_token_id if gen.pad_token_id is not None else self.processor.tokenizer.pad_token_id
        tower = getattr(getattr(self.model, "model", None), "vision_model", None)
        self._images_once = RequestImagesOnce(tower) if tower is not None and \
            not takes_encoder_outputs(self.model) else None
        self._grammars = None  # constrained.AnswerGrammars, made on the first constrained request

    def _special_token_strings(self) -> list[str]:
        """The tokenizer's special tokens and the processor's markers (image, video, ...), as text: a prompt that
        carries one as text gets the token itself (an image marker with no image makes the processor raise)."""
        tok = self.processor.tokenizer
        added = [t.content for t in getattr(tok, "added_tokens_decoder", {}).values() if t.special]
        markers = [v for a, v in vars(self.processor).items() if a.endswith("_token") and isinstance(v, str)]
        return [*tok.all_special_tokens, *added, *markers]

    def _template_keeps_system(self) -> bool:
        """Some chat templates reject or silently drop a system turn; then it goes into the user text."""
        probe = [{"role": "system", "content": [{"type": "text", "text": _SYSTEM_PROBE}]},
                 {"role": "user", "content": [{"type": "text", "text": "hi"}]}]
        try:
            return _SYSTEM_PROBE in self.processor.apply_chat_template(probe, add_generation_prompt=True)
        except Exception:  # noqa: BLE001 - a template's raise_exception() surfaces as jinja2 TemplateError
            return False

    def _conversation(self, request: GenerationRequest) -> list[dict]:
        user_text = request.user
        messages = []
        if request.system and self._system_role:
            messages.append({"role": "system", "content": [{"type": "text", "text": request.system}]})
        elif request.system:
            user_text = f"{request.system}\n\n{request.user}"
        content = [{"type": "image", "image": to_pil(im)} for im in request.images]
        content.append({"type": "text", "text": user_text})
        messages.append({"role": "user", "content": content})
        return messages

    def _answer_constraint(self, fmt: AnswerFormat, max_new: int):
        """A logits processor holding a batch's answers to `fmt` (the grammars compiled once, then kept)."""
        if self._grammars is None:
            from openemma.backbones.constrained import AnswerGrammars
            vocab = self.model.get_output_embeddings().weight.shape[0]  # may exceed the tokenizer's (padding)
            self._grammars = AnswerGrammars(self.processor.tokenizer, vocab, self._eos)
        return self._grammars.processor(fmt, max_new)

    def _run(self, requests: Sequence[GenerationRequest], temperature: float, max_new: int,
             cancel: threading.Event | None, fmt: AnswerFormat | None = None) -> list[Generation]:
        t0 = time.perf_counter()
        inputs = self.processor.apply_chat_template(
            [self._conversation(r) for r in requests], add_generation_prompt=True, tokenize=True,
            return_dict=True, return_tensors="pt", processor_kwargs={"padding": True, "padding_side": "left"})
        inputs = dict(inputs.to(self.model.device, dtype=self.dtype))
        with torch.inference_mode():
            encoded = encode_images_once(self.model, inputs, [image_key(im) for r in requests for im in r.images])
        if encoded is not None:
            del inputs["pixel_values"]
            inputs["mm_encoder_outputs"] = encoded
        kwargs = {"max_new_tokens": max_new, "do_sample": temperature > 0, "pad_token_id": self._pad,
                  **self.generate_kwargs}
        if temperature > 0:
            kwargs["temperature"] = temperature
        if cancel is not None:
            kwargs["stopping_criteria"] = StoppingCriteriaList([_CancelCriteria(cancel)])
        if fmt is not None:
            kwargs["logits_processor"] = LogitsProcessorList([self._answer_constraint(fmt, max_new)])
        once = self._images_once.batch([tuple(image_key(im) for im in r.images) for r in requests]) \
            if self._images_once is not None and encoded is None else contextlib.nullcontext()
        with torch.inference_mode(), once:
            ids = self.model.generate(**inputs, **kwargs)
        check_cancel(cancel)
        n_in = inputs["input_ids"].shape[1]
        new = ids[:, n_in:].cpu()
        texts = self.processor.batch_decode(new, skip_special_tokens=True)
        seconds = time.perf_counter() - t0
        prompt_tokens = inputs["attention_mask"].sum(dim=1).tolist()
        out = []
        for row, text, n_prompt in zip(new.tolist(), texts, prompt_tokens):
            stop = next((i for i, t in enumerate(row) if t in self._eos), None)
            out.append(Generation(text.strip(), seconds, int(n_prompt), len(row) if stop is None else stop + 1,
                                  "length" if stop is None else "stop"))
        return out

    def generate(self, requests: Sequence[GenerationRequest],
                 cancel: threading.Event | None = None) -> list[Generation]:
        """Requests with the same sampling settings and answer format run as one left-padded batch (up to
        batch_size)."""
        if getattr(self, "model", None) is None:
            raise BackboneError(f"{self.name} is closed")
        groups: dict[tuple[float, int, AnswerFormat | None], list[int]] = {}
        for i, r in enumerate(requests):
            key = (float(r.temperature), int(r.max_new_tokens or self.max_new_tokens), r.answer_format)
            groups.setdefault(key, []).append(i)
        out: list[Generation | None] = [None] * len(requests)
        for (temperature, max_new, fmt), idx in groups.items():
            for s in range(0, len(idx), self.batch_size):
                chunk = idx[s:s + self.batch_size]
                check_cancel(cancel)
                try:
                    gens = self._run([requests[i] for i in chunk], temperature, max_new, cancel, fmt)
                except (Cancelled, BackboneError):
                    raise
                except torch.cuda.OutOfMemoryError as exc:
                    raise BackboneError(f"{self.name} ran out of GPU memory on a batch of {len(chunk)}: "
                                        f"lower batch_size or max_new_tokens ({exc})") from exc
                except Exception as exc:
                    raise BackboneError(f"{self.name} failed to generate: {type(exc).__name__}: {exc}") from exc
                for i, g in zip(chunk, gens):
                    out[i] = g
        return out  # type: ignore[return-value]

    def close(self) -> None:
        """Drop the model and processor and give cached GPU memory back to the driver."""
        self.model = None
        self.processor = None
        gc.collect()
        if torch.cuda.is_available():
            torch.cuda.empty_cache()

    def __repr__(self) -> str:
        state = "closed" if getattr(self, "model", None) is None else f"on {self.device}, {str(self.dtype)[6:]}"
        return f"<TransformersBackbone {self.name!r} ({self.model_id}) {state}>"
