"""A closed-loop step's own layer in the 3D view: the logged ego path as a ghost, the path the car really drove,
and where the rollout ended with why, in the step's ego frame (under /traj, so placed as every trajectory).
Made once, updated in place; a dataset keyframe, or the Layers panel's past and prediction off, hides it."""
from __future__ import annotations

import numpy as np
import viser

GHOST_RGB = (170, 170, 170)
EXECUTED_RGB = (255, 140, 0)
END_RGB = (220, 40, 40)
Z_M = 0.09  # above the map and the trajectories (layers.TRAJECTORY_Z_M 0.06), below the violations' stretches
END_CROSS_M = 1.2


def segments(xy: np.ndarray, z_m: float = Z_M) -> np.ndarray:
    """(n-1, 2, 3) float32 segments along an (n, 2) path, at height z_m."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) < 2:
        return np.zeros((0, 2, 3), np.float32)
    p = np.column_stack([xy, np.full(len(xy), z_m)])
    return np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)


def cross(xy, half_m: float = END_CROSS_M) -> np.ndarray:
    """(2, 2, 3) an X on the ground at `xy`."""
    x, y = (float(v) for v in xy)
    d = half_m
    return np.array([[[x - d, y - d, Z_M], [x + d, y + d, Z_M]], [[x - d, y + d, Z_M], [x + d, y - d, Z_M]]],
                    np.float32)


class RolloutLayer:
    def __init__(self, scene: viser.SceneApi):
        empty = np.zeros((0, 2, 3), np.float32)
        self.ghost = scene.add_line_segments("/traj/rollout/ghost", empty, GHOST_RGB, thickness=3.0,
                                             thickness_units="screen", visible=False)
        self.executed = scene.add_line_segments("/traj/rollout/executed", empty, EXECUTED_RGB, thickness=4.0,
                                                thickness_units="screen", visible=False)
        self.end = scene.add_line_segments("/traj/rollout/end", empty, END_RGB, thickness=5.0,
                                           thickness_units="screen", visible=False)
        self.end_label = scene.add_label("/traj/rollout/end_label", "", visible=False, font_screen_scale=0.8,
                                         anchor="bottom-center")

    def show(self, paths, past: bool, prediction: bool) -> None:
        """`paths`: the step's `controllers.closed_loop.StepPaths` (None: not a rollout's step); the ghost and the
        executed path follow the Layers panel's past, the end its prediction."""
        on = paths is not None
        self.ghost.visible = on and past and len(paths.logged_xy) >= 2
        self.executed.visible = on and past and len(paths.executed_xy) >= 2
        if self.ghost.visible:
            self.ghost.points = segments(paths.logged_xy)
        if self.executed.visible:
            self.executed.points = segments(paths.executed_xy)
        ended = on and prediction and paths.end_xy is not None
        self.end.visible = self.end_label.visible = ended
        if ended:
            self.end.points = cross(paths.end_xy)
            self.end_label.position = (float(paths.end_xy[0]), float(paths.end_xy[1]), 2.0)
            self.end_label.text = f"ended: {paths.ending.text}" if paths.ending is not None else "ended"
