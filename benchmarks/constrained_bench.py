"""Generation time with constrained answers (xgrammar as a logits processor) over free generation, for the same
number of new tokens, on a tiny random-weight Qwen2-VL; and the grammars' compile time (once per format).

The constrained batch reasons freely until its token budget is just enough for the answer, then writes the
marker and `--n-future` pairs and stops; its decoding steps (the longest row's tokens) are counted and the free
batch is made to run exactly as many (min_new_tokens = max_new_tokens). Both sides are interleaved. The model
runs on CPU with one thread and its tokenizer has 800 tokens: a real model's 150k vocabulary makes each mask
larger, and each forward pass far longer, so check a real model with `--model DIR` where one is at hand. For
the size of that mask the script also times the processor's own work per decoding step (`AnswerConstraint`:
accept the token, fill the mask, apply it to the logits) on a synthetic `--vocab` of distinct byte strings
(default 151,646, Qwen2's), driven through a reasoning and an answer one character-token at a time.
Target: constrained at most 1.3x the free time.

    python benchmarks/constrained_bench.py [--layers 4 --hidden 64 --tokens 256 --batch 4 --repeats 5 --vocab N]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
from common import interleaved_medians, print_result  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from openemma.backbones import AnswerFormat, GenerationRequest, load_backbone  # noqa: E402
from openemma.backbones.constrained import AnswerConstraint, AnswerGrammars, compile_answer_grammars  # noqa: E402
from openemma.parsing import parse_speed_curvature  # noqa: E402
from tests.plan_frames import road_image  # noqa: E402
from tests.tiny_vlms import build_tiny_vlm  # noqa: E402

QUESTIONS = ["Plan the next 5 s of the car.", "A car ahead brakes: plan the next 5 s.",
             "The light turns green: plan the next 5 s.", "A pedestrian waits on the right: plan the next 5 s."]


def synthetic_vocab_s(vocab: int, fmt: AnswerFormat, batch: int) -> tuple[float, float]:
    """Seconds to compile the grammars and median seconds of one AnswerConstraint call on a batch, over a synthetic
    vocabulary of `vocab` tokens: the 95 printable characters, distinct random strings of 2-8 of them, an end."""
    import xgrammar as xgr
    rng = np.random.default_rng(0)
    chars = [chr(c) for c in range(32, 127)]
    tokens, seen = list(chars), set(chars)
    while len(tokens) < vocab - 1:
        t = "".join(rng.choice(chars, rng.integers(2, 9)))
        if t not in seen:
            seen.add(t)
            tokens.append(t)
    tokens.append("</s>")
    info = xgr.TokenizerInfo(tokens, stop_token_ids=[vocab - 1])
    t0 = time.perf_counter()
    free, now = compile_answer_grammars(xgr.GrammarCompiler(info, max_threads=1), fmt)
    compile_s = time.perf_counter() - t0
    opens = frozenset(i for i, t in enumerate(tokens) if "[" in t)
    text = "Keep the lane and slow a little for the car ahead. " * 2 + fmt.answer_text([(5.25, -0.0123)] * fmt.n_future)
    ids = [chars.index(ch) for ch in text] + [vocab - 1]
    proc = AnswerConstraint(free, now, opens, fmt.max_answer_chars() + 1, 10 * len(ids), vocab)
    scores = torch.zeros(batch, vocab)
    times = []
    for n in range(len(ids)):
        input_ids = torch.tensor([[0] + ids[:n]] * batch)
        t0 = time.perf_counter()
        proc(input_ids, scores)
        times.append(time.perf_counter() - t0)
    return compile_s, float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--tokens", type=int, default=256, help="max_new_tokens of the constrained batch")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--n-future", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--vocab", type=int, default=151646, help="synthetic vocabulary of the mask timing")
    ap.add_argument("--model", help="a model directory instead of the tiny random Qwen2-VL")
    args = ap.parse_args()
    torch.set_num_threads(1)
    model_dir = args.model or str(build_tiny_vlm("qwen2_vl", os.path.join(tempfile.mkdtemp(prefix="constrained_bench_"),
                                                                         "models"), hidden=args.hidden,
                                                 layers=args.layers))
    bb = load_backbone("transformers", model=model_dir, max_new_tokens=args.tokens)
    fmt = AnswerFormat(args.n_future)
    image = road_image(0, (640, 360))
    questions = [QUESTIONS[i % len(QUESTIONS)] for i in range(args.batch)]

    import xgrammar  # noqa: F401 - imported before the clock starts: compile time only
    eos = bb.model.generation_config.eos_token_id
    t0 = time.perf_counter()
    AnswerGrammars(bb.processor.tokenizer, bb.model.get_output_embeddings().weight.shape[0],
                   eos if isinstance(eos, list) else [eos]).get(fmt)
    compile_s = time.perf_counter() - t0

    constrained = [GenerationRequest(q, images=[image], answer_format=fmt) for q in questions]
    gens = bb.generate(constrained)
    statuses = [parse_speed_curvature(g.text, n_future=args.n_future).status for g in gens]
    if statuses != ["complete"] * args.batch:
        raise SystemExit(f"constrained answers did not all parse completely: {statuses}")
    steps = max(g.completion_tokens for g in gens)
    free = [GenerationRequest(q, images=[image], max_new_tokens=steps) for q in questions]

    def run_free():
        bb.generate_kwargs = {"min_new_tokens": steps}
        out = bb.generate(free)
        assert all(g.completion_tokens == steps for g in out), [g.completion_tokens for g in out]

    def run_constrained():
        bb.generate_kwargs = {}
        out = bb.generate(constrained)
        assert max(g.completion_tokens for g in out) == steps  # greedy: the same answers every time

    vocab_compile_s, step_s = synthetic_vocab_s(args.vocab, fmt, args.batch)
    t = interleaved_medians({"free": run_free, "constrained": run_constrained}, repeats=args.repeats, warmup=1)
    ratio = t["constrained"] / t["free"]
    name = args.model or f"tiny Qwen2-VL ({args.layers} layers, hidden {args.hidden})"
    print(f"{name}, batch of {args.batch}, {steps} decoding steps each side, CPU, 1 thread")
    print(f"  free        : {t['free'] * 1e3:8.1f} ms/batch ({t['free'] / steps * 1e3:.2f} ms/step)")
    print(f"  constrained : {t['constrained'] * 1e3:8.1f} ms/batch ({t['constrained'] / steps * 1e3:.2f} ms/step)")
    print(f"  -> constrained / free = {ratio:.3f} (target <= 1.3); grammars compiled once in {compile_s * 1e3:.1f} ms")
    print(f"  constrained tokens per row: {[g.completion_tokens for g in gens]}")
    print(f"  the processor's own work per step on a {args.vocab:,}-token vocabulary, batch {args.batch}: "
          f"{step_s * 1e3:.3f} ms (grammars compiled in {vocab_compile_s:.2f} s)")
    print_result({"free_s": t["free"], "constrained_s": t["constrained"], "constrained_over_free_ratio": ratio,
                  "target_ratio_max": 1.3, "compile_s": compile_s,
                  "synthetic_vocab": args.vocab, "synthetic_vocab_step_s": step_s,
                  "synthetic_vocab_compile_s": vocab_compile_s, "steps": steps, "batch": args.batch,
                  "layers": args.layers, "hidden": args.hidden, "n_future": args.n_future})


if __name__ == "__main__":
    main()
