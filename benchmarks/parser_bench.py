"""Parser time on runs of blank lines (20k, 40k, 80k), on 1 MB texts of many shapes and on a 10 kB
realistic answer (reasoning, then the final answer), this tree beside another revision's parser
(`--against`, e.g. HEAD before a change, run in a subprocess with a time limit because a quadratic
parser takes hours on a megabyte of newlines); then, where the three LightEMMA runs are there
(/work/shared/lightemma-runs, or OPENEMMA_LIGHTEMMA_RUNS), per model the share of the answers that
`ast.literal_eval` reads as pairs that parse to exactly those pairs, and the mean time per answer.

Target: every shape under 0.1 s; 64k blank lines about 4x the time of 16k (linear); the 10 kB answer
and the mean real answer under 2 ms; agreement with literal_eval 1.0.

    python benchmarks/parser_bench.py [--against HEAD --limit-s 30 --repeats 3]
"""
from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, ROOT)
from common import print_result  # noqa: E402

MB = 1_000_000
ANSWER = "Final answer: " + ", ".join("[5.0, 0.01]" for _ in range(10))
RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS") or Path(ROOT).parent / "shared" / "lightemma-runs")
MODELS = ("gpt-4o", "qwen-2.5-7b", "llama-3.2-11b")


def _fill(unit: str, n: int) -> str:
    return (unit * (n // len(unit) + 1))[:n]


def shapes(n: int = MB) -> dict[str, str]:
    """Texts of n characters that stress one regex each (the answer marker, pairs, keyed pairs, lists, gaps)."""
    return {"newlines": "\n" * n, "answer_then_newlines": ANSWER + "\n" * (n - len(ANSWER)), "spaces": " " * n,
            "mixed_whitespace": _fill(" \n\t", n), "punct_lines": _fill("*\n", n), "brackets": "[" * n,
            "open_close": _fill("[]", n), "digits": "1" * n, "bracket_digits": "[" + "1" * (n - 1),
            "final": _fill("final ", n), "final_answer": _fill("final answer ", n), "answer_lines": _fill("Answer:\n", n),
            "pairs": _fill("[5.0, 0.01], ", n), "pairs_lines": _fill("- (5.0, 0.01)\n", n),
            "keyed": _fill("speed: 1 ", n), "speed_list": "speeds: [" + _fill("1, ", n - 9),
            "latex": _fill("\\left( ", n), "paren_numbers": _fill("(1 1 ", n),
            # numbers between pairs: every gap is checked for a garbled pair
            "garbled_pairs": _fill("(1 1)1", n), "pairs_and_numbers": _fill("[1, 2] 3 ", n)}


HISTORY = [(4.0 + 0.2 * i, 0.001 * i) for i in range(10)]


def realistic_answer(n: int = 10_000) -> str:
    """About n characters of chain-of-thought as models write it (the scene, the restated history, a
    step-by-step plan with pairs in prose), then the final answer: every pattern has work to do."""
    hist = ", ".join(f"[{s:.1f}, {k:.3f}]" for s, k in HISTORY)
    head = (f"**Scene.** The ego car drove {hist} over the last 5 s: it speeds up gently on a straight road.\n"
            "A pedestrian waits on the right kerb about 12.5 m ahead; the light 40 m ahead is green (2 lanes).\n"
            "A parked truck fills the right lane from 20 m to 31 m, so I keep the lane, curvature near 0.\n\n")
    steps, i = [], 0
    while len(head) + sum(map(len, steps)) < n - 200:
        v, k = 6.0 + 0.1 * (i % 10), 0.001 * (i % 3)
        steps.append(f"{i % 10 + 1}. At t = {0.5 * (i % 10 + 1):.1f} s I keep about ({v:.2f} m/s, {k:.4f} 1/m): "
                     f"the gap to the car ahead stays above {15 + i % 7} m and the speed limit is 13.9 m/s.\n")
        i += 1
    answer = "\n**Final answer:** [" + ", ".join(f"({6.0 + 0.1 * j:.2f}, {0.001 * (j % 3):.3f})"
                                               for j in range(10)) + "]"
    return head + "".join(steps) + answer


def cases() -> dict[str, str]:
    out = {f"newlines_{k}k": "\n" * (1000 * k) for k in (16, 20, 40, 64, 80)}
    out.update({f"{name}_1mb": text for name, text in shapes().items()})
    out["answer_10kb"] = realistic_answer()
    out["answer_10kb_unmarked"] = out["answer_10kb"].replace("**Final answer:**", "So:")  # the whole text is searched
    return out


CASE_HISTORY = {"answer_10kb": HISTORY, "answer_10kb_unmarked": HISTORY}  # the history the answer restates


def load_parser(path: str):
    spec = importlib.util.spec_from_file_location("parsing_under_test", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module.parse_speed_curvature


def best_seconds(parse, text: str, repeats: int, history=None) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        parse(text, history)
        best = min(best, time.perf_counter() - t0)
    return best


def literal_pairs(text: str) -> list[tuple[float, float]] | None:
    """The pairs LightEMMA reads (ast.literal_eval: a list of 2-tuples of numbers), None for its error frames."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return None
    ok = isinstance(value, (list, tuple)) and value and all(
        isinstance(p, (list, tuple)) and len(p) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in value)
    return [(float(a), float(b)) for a, b in value] if ok else None


def real_runs(parse) -> dict[str, float]:
    """Per LightEMMA run: answers, those literal_eval reads as pairs, the share of those parsed to exactly
    those pairs (six asked for), and the mean parse time per answer."""
    figures: dict[str, float] = {}
    for model in MODELS:
        n = read = same = 0
        seconds = 0.0
        for path in sorted((RUNS / model / "output").glob("scene-*.json")):
            for frame in json.loads(path.read_text())["frames"]:
                text, history = frame["inference"]["pred_actions_str"], frame["ego_info"]["obs_actions"]
                t0 = time.perf_counter()
                r = parse(text, history, n_future=6)
                seconds += time.perf_counter() - t0
                n += 1
                expected = literal_pairs(text)
                if expected is not None:
                    read += 1
                    same += (r.status, r.pairs) == ("complete" if len(expected) >= 6 else "partial", expected[:6])
        figures.update({f"{model}_answers": n, f"{model}_literal_eval_read": read,
                        f"{model}_agreement": same / read, f"{model}_mean_s": seconds / n})
    return figures


def baseline_seconds(path: str, case: str, limit_s: float) -> float | None:
    """One parse of `case` by the parser at `path` in a fresh process; None past `limit_s`."""
    code = (f"import sys; sys.path.insert(0, {HERE!r}); "
            f"from parser_bench import CASE_HISTORY, best_seconds, cases, load_parser; "
            f"print(best_seconds(load_parser({path!r}), cases()[{case!r}], 1, CASE_HISTORY.get({case!r})))")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit_s, check=True)
    except subprocess.TimeoutExpired:
        return None
    return float(out.stdout.split()[-1])


def baseline_real_runs(path: str, limit_s: float) -> dict[str, float] | None:
    """real_runs() of the parser at `path` in a fresh process; None past `limit_s`."""
    code = (f"import sys, json; sys.path.insert(0, {HERE!r}); from parser_bench import real_runs, load_parser; "
            f"print(json.dumps(real_runs(load_parser({path!r}))))")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit_s, check=True)
    except subprocess.TimeoutExpired:
        return None
    return json.loads(out.stdout.splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", help="a git revision whose openemma/parsing.py is timed beside this tree's")
    ap.add_argument("--limit-s", type=float, default=30.0, help="time limit of each baseline parse")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    parse = load_parser(os.path.join(ROOT, "openemma", "parsing.py"))
    base_path = None
    if args.against:
        src = subprocess.run(["git", "show", f"{args.against}:openemma/parsing.py"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout
        fd, base_path = tempfile.mkstemp(suffix="_parsing.py")
        with os.fdopen(fd, "w") as fh:
            fh.write(src)
    figures: dict[str, float | None] = {}
    print(f"{'case':28s} {'this tree':>10s}" + (f" {args.against:>12s}" if base_path else ""))
    try:
        for case, text in cases().items():
            figures[f"{case}_s"] = now = best_seconds(parse, text, args.repeats, CASE_HISTORY.get(case))
            line = f"{case:28s} {now:9.4f}s"
            if base_path:
                before = baseline_seconds(base_path, case, args.limit_s)
                figures[f"{case}_before_s"] = before
                line += f" {before:11.4f}s" if before is not None else f" {'>' + format(args.limit_s, 'g'):>11s}s"
            print(line, flush=True)
        if RUNS.is_dir():
            runs = {"this tree": real_runs(parse)}
            if base_path:
                runs[args.against] = baseline_real_runs(base_path, 10 * args.limit_s)
            print(f"\nLightEMMA runs ({RUNS}): answers literal_eval reads as pairs that parse to exactly them")
            for model in MODELS:
                line = f"{model:14s}"
                for name, run in runs.items():
                    line += (f"  {name}: {run[f'{model}_agreement']:.2%} of {run[f'{model}_literal_eval_read']:,},"
                             f" {run[f'{model}_mean_s'] * 1e3:.3f} ms/answer" if run else f"  {name}: timed out")
                print(line)
            figures.update(runs["this tree"])
            if base_path and runs[args.against]:
                figures.update({f"{k}_before": v for k, v in runs[args.against].items()})
        else:
            print(f"\nno LightEMMA runs at {RUNS} (set OPENEMMA_LIGHTEMMA_RUNS): real answers not timed")
    finally:
        if base_path:
            os.unlink(base_path)
    mb = [v for k, v in figures.items() if k.endswith("_1mb_s")]
    figures["max_1mb_s"] = max(mb)
    figures["newlines_64k_over_16k_ratio"] = figures["newlines_64k_s"] / figures["newlines_16k_s"]
    print(f"slowest 1 MB shape: {max(mb):.4f} s (target < 0.1); 64k/16k blank lines: "
          f"{figures['newlines_64k_over_16k_ratio']:.1f}x (linear: about 4); 10 kB answer: "
          f"{figures['answer_10kb_s'] * 1e3:.3f} ms (target < 2)")
    print_result(figures)


if __name__ == "__main__":
    main()
