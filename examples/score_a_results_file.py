"""Run a tiny evaluation, then score its results file yourself in both L2 conventions.

Demonstrates: `openemma.cli.eval` as a library (`EvalArgs` and `run`, with `limit` for a quick
look); `results.jsonl`, one JSON object per sample with the prediction (`trajectory_xy`) and the
ground truth (`gt_future_xy`); `l2_errors` in every convention of `CONVENTIONS`: ST-P3 (the paper's:
the mean error up to t) and UniAD (the error at t), whose gap shows how much of a reported number
is the convention.

    python examples/score_a_results_file.py --out /tmp/eval   # default: a temporary folder
"""
import json
import tempfile
from pathlib import Path

import numpy as np
import tyro

from openemma.cli.eval import EvalArgs, run
from openemma.metrics import CONVENTIONS, l2_errors


def main(out: Path | None = None, scene: str = "scene-0002", limit: int = 6) -> None:
    """Evaluate the first `limit` eligible keyframes of a scene; print each one's L2 in both conventions.

    Args:
        out: folder for results.jsonl and the summaries (default: a temporary folder, deleted after).
    """
    with tempfile.TemporaryDirectory(prefix="openemma-eval-") as tmp:
        folder = out or Path(tmp)
        if run(EvalArgs(out=folder, scenes=(scene,), limit=limit, progress=False)) != 0:
            raise SystemExit(f"the evaluation had errors; see {folder / 'errors.jsonl'}")
        lines = (folder / "results.jsonl").read_text(encoding="utf-8").splitlines()
        records = [json.loads(line) for line in lines if line.strip()]

    horizons = ("1s", "2s", "3s", "avg")
    scores = {c: [l2_errors(r["trajectory_xy"], r["gt_future_xy"], c) for r in records] for c in CONVENTIONS}
    print(f"\n{'':18}" + "".join(f" | {c + ' L2 (m)':^23}" for c in CONVENTIONS))
    print(f"{'sample':8} {'status':9}" + "".join(" | " + " ".join(f"{h:>5}" for h in horizons) for _ in CONVENTIONS))
    for i, rec in enumerate(records):
        print(f"{rec['sample_token'][:8]:8} {rec['status']:9}"
              + "".join(" | " + " ".join(f"{scores[c][i][h]:5.2f}" for h in horizons) for c in CONVENTIONS))
    print(f"{'mean':18}" + "".join(" | " + " ".join(f"{np.nanmean([s[h] for s in scores[c]]):5.2f}" for h in horizons)
                                   for c in CONVENTIONS))

if __name__ == "__main__":
    tyro.cli(main)
