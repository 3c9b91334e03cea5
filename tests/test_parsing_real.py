"""parse_speed_curvature held to real answers: three LightEMMA runs on nuScenes (GPT-4o, Qwen2.5-VL-7B,
Llama-3.2-11B; 3,908 frames each, /work/shared/lightemma-runs/README.md).

LightEMMA reads an answer with `ast.literal_eval` (a list of 2-tuples of numbers, anything else an
error frame). Every answer it reads must parse to exactly those pairs; every answer it cannot read
must be refused (none/invalid) or give every number of the text in order, never a guess.
"""
from __future__ import annotations

import ast
import functools
import json
import os
import re
from pathlib import Path

import pytest

from openemma.parsing import MAX_ABS_CURVATURE_PER_M, SPEED_RANGE_MPS, parse_speed_curvature

RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS")
            or Path(__file__).resolve().parents[1].parent / "shared" / "lightemma-runs")
MODELS = ("gpt-4o", "qwen-2.5-7b", "llama-3.2-11b")
N_FUTURE = 6  # LightEMMA asks for six (speed, curvature) pairs, 0.5 s apart
FRAMES_PER_RUN = 3908
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")


@functools.lru_cache(maxsize=None)
def answers(model: str) -> list[tuple[str, str, list[list[float]]]]:
    """(scene and frame, raw final answer, the six past [speed, curvature] pairs shown) of one run."""
    folder = RUNS / model / "output"
    if not folder.is_dir():
        pytest.skip(f"no LightEMMA run at {folder} (set OPENEMMA_LIGHTEMMA_RUNS to the folder of the runs)")
    out = []
    for path in sorted(folder.glob("scene-*.json")):
        for f in json.loads(path.read_text())["frames"]:
            out.append((f"{path.stem} frame {f['frame_index']}", f["inference"]["pred_actions_str"],
                        f["ego_info"]["obs_actions"]))
    return out


def literal_pairs(text: str) -> list[tuple[float, float]] | None:
    """The pairs LightEMMA reads from an answer, or None where it scores an error frame."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None
    if not isinstance(value, (list, tuple)) or not value:
        return None
    if not all(isinstance(p, (list, tuple)) and len(p) == 2
               and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in value):
        return None
    return [(float(s), float(k)) for s, k in value]


def _report(bad: list[str], of: int) -> str:
    return f"{len(bad)} of {of} answers:\n" + "\n".join(bad[:10])


@pytest.mark.parametrize("model", MODELS)
def test_every_answer_literal_eval_reads_parses_to_exactly_those_pairs(model):
    frames = answers(model)
    assert len(frames) == FRAMES_PER_RUN
    read, bad = 0, []
    for where, text, history in frames:
        expected = literal_pairs(text)
        if expected is None:
            continue
        read += 1
        r = parse_speed_curvature(text, history=history, n_future=N_FUTURE)
        status = "complete" if len(expected) >= N_FUTURE else "partial"
        implausible = any(not SPEED_RANGE_MPS[0] <= s <= SPEED_RANGE_MPS[1] or abs(k) > MAX_ABS_CURVATURE_PER_M
                          for s, k in expected[:N_FUTURE])
        if (r.status, r.pairs, bool(r.implausible)) != (status, expected[:N_FUTURE], implausible):
            bad.append(f"{where}: {text[:120]!r} -> {r.status} {r.pairs[:2]}... {r.message}")
    assert read > 0.9 * len(frames)
    assert not bad, _report(bad, read)


@pytest.mark.parametrize("model", MODELS)
def test_answers_literal_eval_cannot_read_are_refused_or_give_every_number_in_order(model):
    """Missing commas or a wrong bracket leave every number readable; arithmetic, garbled numbers, flat
    lists and runaway output are refused: none or invalid, with the reason."""
    failed, bad = 0, []
    for where, text, history in answers(model):
        if literal_pairs(text) is not None:
            continue
        failed += 1
        r = parse_speed_curvature(text, history=history, n_future=N_FUTURE)
        numbers = [float(t) for t in _NUMBER.findall(text)]
        if r.status in ("none", "invalid"):
            ok = r.pairs == [] and r.message
        else:
            ok = [v for p in r.pairs for v in p] == numbers
        if not ok:
            bad.append(f"{where}: {text[:120]!r} -> {r.status} {r.pairs[:2]}... {r.message}")
    assert not bad, _report(bad, failed)
