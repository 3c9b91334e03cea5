"""Results lines as two engines' records are compared: without their timings, and numbers to 1e-12.

The same plan computed in two processes can differ in the last bit or two of a float: numpy's small matrix
products go through OpenBLAS, whose kernel (chosen for the CPU a process starts on) and packing may round
differently, so a curvature of 0.01 comes back as 0.00999999999999987 in one and ...877 in the other."""
from __future__ import annotations

import json
import math
from pathlib import Path

TIMING_KEYS = ("seconds", "created_unix")  # the only fields two runs of the same plans may differ in
REL_TOL = 1e-12


def untimed(value):
    """A results line (or part of one) without its timings."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def untimed_records(out: Path) -> dict[str, dict]:
    """A results file's lines by sample token, without their timings."""
    lines = [json.loads(line) for line in (Path(out) / "results.jsonl").read_text().splitlines()]
    return {line["sample_token"]: untimed(line) for line in lines}


def first_difference(a, b, path: str = "") -> str | None:
    """Where `a` and `b` differ (floats beyond REL_TOL), None where they agree."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                return f"{path}.{key}: only in {'the first' if key in a else 'the second'}"
            found = first_difference(a[key], b[key], f"{path}.{key}")
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} against {len(b)} items"
        return next((d for i, (u, v) in enumerate(zip(a, b)) if (d := first_difference(u, v, f"{path}[{i}]"))), None)
    if isinstance(a, float) and isinstance(b, float | int) and not isinstance(b, bool):
        return None if math.isclose(a, b, rel_tol=REL_TOL, abs_tol=1e-15) else f"{path}: {a!r} against {b!r}"
    return None if a == b else f"{path}: {a!r} against {b!r}"
