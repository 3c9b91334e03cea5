"""A `SceneExport` as a rerun recording (.rrd), for `rerun scene.rrd`.

Entities (all under `world`, z up): `world/ego` moves with each keyframe's ego pose; `world/ego/CAM_FRONT`
(its calibration, logged once) holds the pinhole and the image; `world/ego/LIDAR_TOP` the keyframe's sweeps
motion-compensated into the ego frame; `world/ego/boxes/ground_truth` and `.../detected`;
`world/ego/trajectory/{past,ground_truth}` and `world/ego/runs/run_N` (one per run, in its colour, named by
its label); `reasoning/run_N/<stage>` the prompt and answer as plain text; `scores/run_N/<score>` the L2 and
PDMS on the timelines `keyframe` (the keyframe's place in the export) and `time` (its camera timestamp).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from openemma.export.scene_export import (MISSING_DEPENDENCY, SceneExport, box_arrays, keyframe_scores, path_ego_3d,
                                          stage_texts)
from openemma.render.drawing import DETECTION_RGB, GT_RGB, PAST_RGB, category_rgb

LIDAR_RADIUS_M = 0.04
LINE_RADIUS_M = 0.08
TRAJECTORY_Z_M = 0.05  # just above the ground, so paths are not hidden by it


def _import_rerun():
    try:
        import rerun
    except ImportError as exc:
        raise RuntimeError(MISSING_DEPENDENCY.format(what=".rrd files") + f" ({exc})") from None
    return rerun


def _quaternions_xyzw(wxyz: np.ndarray) -> np.ndarray:
    return np.asarray(wxyz, dtype=float).reshape(-1, 4)[:, [1, 2, 3, 0]]


def write_rrd(scene: SceneExport, path: Path) -> Path:
    """Write the scene to `path` (replaced if it exists) and return it."""
    rr = _import_rerun()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("openemma", recording_id=f"openemma {scene.dataset}")
    rec.save(str(path))
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/ego/CAM_FRONT/image", rr.ViewCoordinates.RDF, static=True)
        for i, run in enumerate(scene.runs):
            rec.log(f"world/ego/runs/run_{i}", rr.AnyValues(name=run.name), static=True)
        calibration = None
        for index, kf in enumerate(scene.keyframes):
            frame, motion = kf.frame, kf.motion
            rec.set_time("keyframe", sequence=index)
            rec.set_time("time", timestamp=frame.timestamp_us * 1e-6)
            rec.log("world/ego", rr.Transform3D(translation=frame.T_world_ego[:3, 3], mat3x3=frame.T_world_ego[:3, :3]))
            camera = (frame.T_ego_cam.tobytes(), frame.K.tobytes(), tuple(frame.image_size_wh))
            if camera != calibration:  # once per scene: a sensor's calibration is fixed within a log
                calibration = camera
                rec.log("world/ego/CAM_FRONT", rr.Transform3D(translation=frame.T_ego_cam[:3, 3],
                                                              mat3x3=frame.T_ego_cam[:3, :3]), static=index == 0)
                rec.log("world/ego/CAM_FRONT/image", rr.Pinhole(image_from_camera=frame.K,
                                                                resolution=list(frame.image_size_wh)), static=index == 0)
            rec.log("world/ego/CAM_FRONT/image", rr.EncodedImage(path=frame.image_path))
            points = frame.points_ego
            rec.log("world/ego/LIDAR_TOP", rr.Points3D(points[:, :3], radii=LIDAR_RADIUS_M))
            _log_boxes(rr, rec, "world/ego/boxes/ground_truth", frame.gt_boxes, None)
            if kf.detected is not None:
                _log_boxes(rr, rec, "world/ego/boxes/detected", kf.detected, DETECTION_RGB)
            rec.log("world/ego/trajectory/past", rr.LineStrips3D([path_ego_3d(motion.past_xy, TRAJECTORY_Z_M)],
                                                                 colors=[PAST_RGB], radii=LINE_RADIUS_M))
            rec.log("world/ego/trajectory/ground_truth", rr.LineStrips3D(
                [path_ego_3d(np.vstack([[0, 0], motion.future_xy]), TRAJECTORY_Z_M)], colors=[GT_RGB],
                radii=LINE_RADIUS_M, labels=["ground truth"]))
            planned = dict((id(run), record) for run, record in scene.records_at(frame.sample_token))
            for i, run in enumerate(scene.runs):
                record = planned.get(id(run))
                entity = f"world/ego/runs/run_{i}"
                if record is None or not record.trajectory_xy:
                    rec.log(entity, rr.Clear(recursive=False))
                else:
                    rec.log(entity, rr.LineStrips3D([path_ego_3d(np.vstack([[0, 0], record.trajectory_xy]),
                                                                 TRAJECTORY_Z_M)],
                                                    colors=[run.rgb], radii=LINE_RADIUS_M, labels=[run.name]))
                if record is None:
                    continue
                for stage, prompt, answer in stage_texts(record):
                    rec.log(f"reasoning/run_{i}/{_entity_part(stage)}", rr.TextDocument(
                        f"{run.name}\n\n{stage} prompt:\n{prompt}\n\n{stage} answer:\n{answer}",
                        media_type=rr.MediaType.TEXT))
                for name, value in keyframe_scores(record).items():
                    rec.log(f"scores/run_{i}/{name}", rr.Scalars(value))
    finally:
        rec.flush()
        rec.disconnect()
    return path


def _log_boxes(rr, rec, entity: str, boxes, rgb) -> None:
    centers, sizes, quats = box_arrays(boxes)
    colours = [rgb] * len(boxes) if rgb is not None else [category_rgb(b.category) for b in boxes]
    rec.log(entity, rr.Boxes3D(centers=centers, sizes=sizes, quaternions=_quaternions_xyzw(quats),
                               labels=[b.category for b in boxes], colors=colours))


def _entity_part(name: str) -> str:
    """A stage name as one entity-path part (letters, digits, _ and - only)."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)[:60] or "stage"
