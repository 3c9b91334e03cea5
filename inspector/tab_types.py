"""The small types that the tab's model, its controllers and its panels share, so that none of them
imports another for a type (panels import no controller, controllers no panel, the model no viser)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from openemma.evaluation.records import RunRecord

# What a tab is busy with: at most one at a time, so Run, Run scene and the recordings refuse to start
# beside each other, and Cancel and the progress bar follow the one that runs.
Busy = Literal["none", "run", "scene run", "recording", "closed loop"]
RecordingKind = Literal["video", "screenshot", "camera_path", "viser"]
CellState = Literal["none", "scored", "failed", "unparsed", "short"]
# The 3D view's reference frame: "ego" keeps the car at the origin (the world moves around it), "world" keeps
# the scene's first keyframe's ego frame fixed (the car drives through a still world).
ReferenceFrame = Literal["ego", "world"]
REFERENCE_FRAMES: tuple[ReferenceFrame, ...] = ("ego", "world")


@dataclass(frozen=True)
class LayerSettings:
    """What the Layers panel toggles; every field maps to one control."""
    lidar: bool = True
    lidar_on_image: bool = False  # the LiDAR projected onto the front image, coloured by depth
    reference_frame: ReferenceFrame = "ego"
    color_mode: str = "height"
    point_size_m: float = 0.03
    box_min_visibility_pct: int = 40  # nuScenes visibility bins start at 0, 40, 60, 80 %
    box_range_m: float = 60.0
    gt_boxes: bool = True
    box_labels: bool = True
    detections: bool = True
    map_drivable: bool = True
    map_crossings: bool = True
    map_dividers: bool = True
    ego_car: bool = True
    frustum: bool = True
    past: bool = True
    gt_future: bool = True
    prediction: bool = True
    corridor: bool = True
    time_labels: bool = True


@dataclass(frozen=True)
class Cell:
    """One keyframe of the strip: its run's state and L2 at 3 s in metres (scored and failed runs)."""
    state: CellState
    l2_3s_m: float | None = None


@dataclass(frozen=True)
class SceneRow:
    """One line of the scene table."""
    name: str
    n_keyframes: int
    n_runs: int
    n_planned: int  # planned by this scene run (the other runs were reused)
    n_errors: int  # keyframes whose planning failed with an error
    by_convention: dict[str, dict]  # convention -> its summary_rows row
    seconds_per_keyframe: float | None  # mean planning time of the runs, cached ones as they were planned


@dataclass(frozen=True)
class Compared:
    """A run compared with the shown one on this keyframe: its slot's letter and colour, a name, and its
    record (None: its variant has no run on this keyframe)."""
    letter: str
    rgb: tuple[int, int, int]
    name: str
    record: RunRecord | None

    @property
    def title(self) -> str:
        return f"{self.letter} · {self.name}"


@dataclass(frozen=True)
class RecordRequest:
    """What the Record tab asks for when a button is pressed, with the outlets the recording reports to."""
    kind: RecordingKind
    size_wh: tuple[int, int]  # pixels
    fps: float
    plan_missing: bool  # plan keyframes without a run first (with the tab's inputs)
    path: Callable[[str, str], Path]  # (scene name, suffix) -> a new file in the recordings folder
    report: Callable[[int, int, str], None]  # (done, total, what)
    finished: Callable[[list[Path]], None]  # the files written ([]: cancelled, nothing written)


@dataclass(frozen=True)
class OpenedRollout:
    """A closed-loop rollout opened as a scene of the tab: `name` is the scene it shows as (the timeline's),
    `tokens` its steps' sample tokens in step order (one keyframe per step), `rollout` the
    `openemma.closed_loop.replay.Rollout` read back (its steps so far while it runs), `source` its folder."""
    name: str
    rollout: Any
    tokens: tuple[str, ...]
    source: str

    @property
    def rollout_id(self) -> str:
        return self.rollout.rollout
