"""Parser time on runs of blank lines (20k, 40k, 80k) and on 1 MB texts of many shapes, this tree
beside another revision's parser (`--against`, e.g. HEAD before a change, run in a subprocess with
a time limit because a quadratic parser takes hours on a megabyte of newlines).

Target: every shape under 0.1 s; 64k blank lines about 4x the time of 16k (linear).

    python benchmarks/parser_bench.py [--against HEAD --limit-s 30 --repeats 3]
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, ROOT)
from common import print_result  # noqa: E402

MB = 1_000_000
ANSWER = "Final answer: " + ", ".join("[5.0, 0.01]" for _ in range(10))


def _fill(unit: str, n: int) -> str:
    return (unit * (n // len(unit) + 1))[:n]


def shapes(n: int = MB) -> dict[str, str]:
    """Texts of n characters that stress one regex each (the answer marker, pairs, keyed pairs, lists)."""
    return {"newlines": "\n" * n, "answer_then_newlines": ANSWER + "\n" * (n - len(ANSWER)), "spaces": " " * n,
            "mixed_whitespace": _fill(" \n\t", n), "punct_lines": _fill("*\n", n), "brackets": "[" * n,
            "open_close": _fill("[]", n), "digits": "1" * n, "bracket_digits": "[" + "1" * (n - 1),
            "final": _fill("final ", n), "final_answer": _fill("final answer ", n), "answer_lines": _fill("Answer:\n", n),
            "pairs": _fill("[5.0, 0.01], ", n), "pairs_lines": _fill("- (5.0, 0.01)\n", n),
            "keyed": _fill("speed: 1 ", n), "speed_list": "speeds: [" + _fill("1, ", n - 9),
            "latex": _fill("\\left( ", n), "paren_numbers": _fill("(1 1 ", n)}


def cases() -> dict[str, str]:
    out = {f"newlines_{k}k": "\n" * (1000 * k) for k in (16, 20, 40, 64, 80)}
    out.update({f"{name}_1mb": text for name, text in shapes().items()})
    return out


def load_parser(path: str):
    spec = importlib.util.spec_from_file_location("parsing_under_test", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module.parse_speed_curvature


def best_seconds(parse, text: str, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        parse(text)
        best = min(best, time.perf_counter() - t0)
    return best


def baseline_seconds(path: str, case: str, limit_s: float) -> float | None:
    """One parse of `case` by the parser at `path` in a fresh process; None past `limit_s`."""
    code = (f"import sys; sys.path.insert(0, {HERE!r}); from parser_bench import cases, load_parser, best_seconds; "
            f"print(best_seconds(load_parser({path!r}), cases()[{case!r}], 1))")
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=limit_s, check=True)
    except subprocess.TimeoutExpired:
        return None
    return float(out.stdout.split()[-1])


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
            figures[f"{case}_s"] = now = best_seconds(parse, text, args.repeats)
            line = f"{case:28s} {now:9.4f}s"
            if base_path:
                before = baseline_seconds(base_path, case, args.limit_s)
                figures[f"{case}_before_s"] = before
                line += f" {before:11.4f}s" if before is not None else f" {'>' + format(args.limit_s, 'g'):>11s}s"
            print(line, flush=True)
    finally:
        if base_path:
            os.unlink(base_path)
    mb = [v for k, v in figures.items() if k.endswith("_1mb_s")]
    figures["max_1mb_s"] = max(mb)
    figures["newlines_64k_over_16k_ratio"] = figures["newlines_64k_s"] / figures["newlines_16k_s"]
    print(f"slowest 1 MB shape: {max(mb):.4f} s (target < 0.1); 64k/16k blank lines: "
          f"{figures['newlines_64k_over_16k_ratio']:.1f}x (linear: about 4)")
    print_result(figures)


if __name__ == "__main__":
    main()
