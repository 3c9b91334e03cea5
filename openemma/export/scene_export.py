"""What an export holds: a list of keyframes (frame, ego motion, detected boxes) and the runs drawn on them.

Every quantity is in the keyframe's ego frame (x forward, y left, z up, metres) unless its name says world;
the writers place the ego in the world with each keyframe's `T_world_ego`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from openemma.data import Dataset, EgoMotion, Frame
from openemma.data.frame import Box3D
from openemma.evaluation.baseline import frame_score
from openemma.evaluation.records import RunRecord
from openemma.geometry import rot_z, wxyz_of
from openemma.metrics import CONVENTIONS_BY_NAME
from openemma.render.drawing import COMPARE_PALETTE, PRED_RGB, RGB

MISSING_DEPENDENCY = ("writing {what} needs the export extra: pip install 'openemma-inspector[export]' "
                      "(rerun-sdk, mcap and foxglove-sdk)")


@dataclass(frozen=True)
class ExportRun:
    """One run (an experiment of a results file, or the plans made now) and the colour it is drawn in."""
    name: str
    rgb: RGB
    records: dict[str, RunRecord]  # by sample token; keyframes it did not plan are absent


@dataclass
class ExportKeyframe:
    frame: Frame
    motion: EgoMotion
    detected: list[Box3D] | None = None  # None: the detector did not run


@dataclass
class SceneExport:
    """The keyframes in time order and the runs, first run in the shown run's blue, the others as compared."""
    dataset: str  # e.g. "demo v1.0-mini", the recording's name
    keyframes: list[ExportKeyframe]
    runs: list[ExportRun] = field(default_factory=list)

    def records_at(self, sample_token: str) -> list[tuple[ExportRun, RunRecord]]:
        return [(run, run.records[sample_token]) for run in self.runs if sample_token in run.records]


def export_runs(named_records: Iterable[tuple[str, Iterable[RunRecord]]]) -> list[ExportRun]:
    """Runs in the inspector's colours: the first as the shown run, the rest in the comparison palette."""
    colours = (PRED_RGB, *COMPARE_PALETTE)
    return [ExportRun(name, colours[i % len(colours)], {r.sample_token: r for r in records})
            for i, (name, records) in enumerate(named_records)]


def gather_scene(ds: Dataset, tokens: list[str], runs: list[ExportRun],
                 detect: Callable[[Frame], list[Box3D]] | None = None) -> SceneExport:
    """The keyframes of `tokens` with their frames and motion, and the detector's boxes when `detect` is given."""
    keyframes = []
    for token in tokens:
        frame = ds.frame(token)
        keyframes.append(ExportKeyframe(frame, ds.ego_motion(token), detect(frame) if detect else None))
    return SceneExport(f"{Path(ds.dataroot).name} {ds.version}", keyframes, runs)


def box_arrays(boxes: list[Box3D]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (N, 3), full sizes along the box's x, y, z (N, 3: nuScenes' wlh as length, width, height) and
    orientations as (N, 4) quaternions w, x, y, z, in the boxes' frame."""
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4))
    centers = np.array([b.center for b in boxes], dtype=float)
    wlh = np.array([b.wlh for b in boxes], dtype=float)
    sizes = wlh[:, [1, 0, 2]]
    quats = np.array([wxyz_of(rot_z(float(b.yaw))) for b in boxes])
    return centers, sizes, quats


def path_ego_3d(xy, z_m: float = 0.0) -> np.ndarray:
    """An (N, 2) ego-frame path on the ground as (N, 3) points at height `z_m`."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), z_m)])


def keyframe_scores(record: RunRecord) -> dict[str, float]:
    """The record's numbers a timeline plot shows: L2 at 1, 2, 3 s (its own convention) and PDMS; only
    the ones that are finite."""
    out = {}
    l2 = frame_score(record, record.convention) if record.convention in CONVENTIONS_BY_NAME else {}
    for key in ("1s", "2s", "3s"):
        value = l2.get(key)
        if isinstance(value, (int, float)) and np.isfinite(value):
            out[f"l2_{key}_m"] = float(value)
    pdms = record.pdm.get("pdms") if isinstance(record.pdm, dict) else None
    if isinstance(pdms, (int, float)) and np.isfinite(pdms):
        out["pdms"] = float(pdms)
    return out


def stage_texts(record: RunRecord) -> list[tuple[str, str, str]]:
    """(stage name, prompt sent, answer received) of each stage, in the order the method ran them."""
    return [(name, stage.prompt, stage.output) for name, stage in record.stages.items()]
