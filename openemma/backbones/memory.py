"""Will a model fit? Parameter counts from safetensors headers (no weights read) against free memory."""
from __future__ import annotations

import json
import struct
from pathlib import Path

from openemma.backbones.base import BackboneError

BYTES_PER_PARAM = {"float32": 4.0, "bfloat16": 2.0, "float16": 2.0, "8bit": 1.0, "4bit": 0.5}
OVERHEAD = 1.2  # activations, vision features and the KV cache of a few thousand tokens at batch 3
GB = 1024 ** 3


def count_parameters(model_dir: Path) -> int | None:
    """Number of weights in a model directory's safetensors files, from their JSON headers only."""
    files = sorted(Path(model_dir).glob("*.safetensors"))
    if not files:
        return None
    total = 0
    for f in files:
        try:
            with open(f, "rb") as fh:
                (n,) = struct.unpack("<Q", fh.read(8))
                header = json.loads(fh.read(n))
        except (OSError, struct.error, ValueError):
            return None
        for name, info in header.items():
            if name == "__metadata__":
                continue
            numel = 1
            for d in info.get("shape", []):
                numel *= int(d)
            total += numel
    return total


def needed_bytes(n_params: int, precision: str) -> int:
    return int(n_params * BYTES_PER_PARAM[precision] * OVERHEAD)


def free_bytes(device: str) -> tuple[int, str]:
    """Free memory where the model will live, and a description of it."""
    if device.startswith("cuda"):
        import torch
        ids = [int(device.split(":")[1])] if ":" in device else range(torch.cuda.device_count())
        free = sum(torch.cuda.mem_get_info(i)[0] for i in ids)
        return free, f"{device} ({len(ids)} GPU(s))"
    import psutil
    return int(psutil.virtual_memory().available), "CPU RAM"


def check_fits(label: str, n_params: int, precision: str, device: str, budget_gb: float | None = None) -> None:
    """Raise a BackboneError that says what to do when the model will not fit."""
    need = needed_bytes(n_params, precision)
    if budget_gb is not None:
        have, where = int(budget_gb * GB), f"the memory budget of {budget_gb:g} GB"
    else:
        have, where = free_bytes(device)
    if need <= have:
        return
    hints = []
    if precision in ("float32", "bfloat16", "float16"):
        hints.append("load it quantized (quantization='4bit' or '8bit', needs bitsandbytes and a CUDA GPU)")
    hints += ["free memory or use a bigger GPU", "serve it with vLLM and use the openai-compatible backbone",
              "or pass check_memory=False to try anyway"]
    raise BackboneError(
        f"{label} does not fit: it needs about {need / GB:.1f} GB ({n_params / 1e9:.2f} B parameters in {precision} "
        f"+ {OVERHEAD - 1:.0%} for activations) and {where} has {have / GB:.1f} GB free. "
        + "; ".join(hints) + ".")
