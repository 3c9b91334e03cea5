"""Import a published LightEMMA run and score real models' answers in every convention.

Demonstrates: `openemma.evaluation.lightemma.import_lightemma` (one RunRecord per frame, whatever
its answer); `read_records` to get them back; `metrics.score` in each of `ALL_CONVENTIONS` from a
record's parsed pairs (stp3 and uniad over the 3 s a LightEMMA answer covers, LightEMMA's own
windows, the original OpenEMMA code's); the parse status of each answer.

    python examples/import_a_lightemma_run.py ../shared/lightemma-runs/gpt-4o --scenes 3
"""
import collections
import tempfile
from pathlib import Path

import numpy as np
import tyro

from openemma.evaluation.lightemma import import_lightemma
from openemma.evaluation.results_file import RESULTS, read_records
from openemma.metrics import ALL_CONVENTIONS, score


def main(run: tyro.conf.Positional[Path], scenes: int = 3) -> None:
    """Import the first `scenes` scene files of one model's run into a temporary folder and score them.

    Args:
        run: one model's LightEMMA folder (holding output/scene-*.json).
    """
    with tempfile.TemporaryDirectory(prefix="openemma-lightemma-") as tmp:
        subset = Path(tmp) / "run" / "output"
        subset.mkdir(parents=True)
        for scene_file in sorted((run / "output").glob("scene-*.json"))[:scenes]:
            (subset / scene_file.name).write_bytes(scene_file.read_bytes())
        (model, n_frames, _), = import_lightemma(subset.parent, Path(tmp) / "out")
        records, _ = read_records(Path(tmp) / "out" / RESULTS)
    print(f"{model}: {n_frames} frames, statuses {dict(collections.Counter(r.status for r in records))}")
    for convention in ALL_CONVENTIONS:
        scores = [score(r.pairs, r.gt_future_xy, convention) for r in records]
        means = {h: np.nanmean([s[h] for s in scores]) for h in ("1s", "2s", "3s")}
        print(f"{convention:>18}: L2 " + " / ".join(f"{means[h]:.2f}" for h in means) + " m (1 / 2 / 3 s)")


if __name__ == "__main__":
    tyro.cli(main)
