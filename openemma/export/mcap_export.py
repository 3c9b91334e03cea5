"""A `SceneExport` as an MCAP file in Foxglove's schemas, for Foxglove (and any MCAP reader).

Topics: `/tf` (foxglove.FrameTransforms: world -> ego each keyframe, ego -> CAM_FRONT), `/LIDAR_TOP`
(foxglove.PointCloud, x y z intensity float32 in the ego frame), `/CAM_FRONT/image` (foxglove.CompressedImage)
and `/CAM_FRONT/calibration` (foxglove.CameraCalibration), `/boxes/ground_truth` and `/boxes/detected`
(foxglove.SceneUpdate: cubes and labels), `/trajectories` (foxglove.SceneUpdate: past, ground truth and one
line per run, in its colour), `/reasoning` (foxglove.Log: each stage's prompt and answer, named by the run) and
`/scores` (JSON: the run's L2 and PDMS). Every message's log time is the keyframe's camera timestamp.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from openemma.export.scene_export import (MISSING_DEPENDENCY, SceneExport, box_arrays, keyframe_scores, path_ego_3d,
                                          stage_texts)
from openemma.geometry import wxyz_of
from openemma.render.drawing import DETECTION_RGB, GT_RGB, PAST_RGB, category_rgb

MAX_IMAGE_BYTES = 32 << 20  # a camera image larger than this is not a nuScenes image
LINE_THICKNESS_M = 0.15
LABEL_FONT_PX = 14
SCORES_SCHEMA = {"type": "object", "properties": {
    "run": {"type": "string"}, "sample_token": {"type": "string"},
    "l2_1s_m": {"type": "number"}, "l2_2s_m": {"type": "number"}, "l2_3s_m": {"type": "number"},
    "pdms": {"type": "number"}}}


def _import_foxglove():
    try:
        import foxglove
        from foxglove import channels, messages
    except ImportError as exc:
        raise RuntimeError(MISSING_DEPENDENCY.format(what=".mcap files") + f" ({exc})") from None
    return foxglove, channels, messages


def write_mcap(scene: SceneExport, path: Path) -> Path:
    """Write the scene to `path` (replaced if it exists) and return it."""
    foxglove, ch, m = _import_foxglove()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    context = foxglove.Context()  # this file's channels only, never the process's global sinks
    writer = foxglove.open_mcap(path, allow_overwrite=True, context=context)
    try:
        tf = ch.FrameTransformsChannel("/tf", context=context)
        lidar = ch.PointCloudChannel("/LIDAR_TOP", context=context)
        image = ch.CompressedImageChannel("/CAM_FRONT/image", context=context)
        calibration = ch.CameraCalibrationChannel("/CAM_FRONT/calibration", context=context)
        gt_boxes = ch.SceneUpdateChannel("/boxes/ground_truth", context=context)
        detected = ch.SceneUpdateChannel("/boxes/detected", context=context)
        paths = ch.SceneUpdateChannel("/trajectories", context=context)
        reasoning = ch.LogChannel("/reasoning", context=context)
        scores = foxglove.Channel("/scores", message_encoding="json", context=context, schema=foxglove.Schema(
            name="openemma.KeyframeScores", encoding="jsonschema", data=json.dumps(SCORES_SCHEMA).encode()))
        for kf in scene.keyframes:
            frame, motion = kf.frame, kf.motion
            t_ns = int(frame.timestamp_us) * 1000
            stamp = m.Timestamp(sec=t_ns // 10**9, nsec=t_ns % 10**9)
            tf.log(m.FrameTransforms(transforms=[_transform(m, stamp, "world", "ego", frame.T_world_ego),
                                                 _transform(m, stamp, "ego", "CAM_FRONT", frame.T_ego_cam)]),
                   log_time=t_ns)
            lidar.log(_point_cloud(m, stamp, frame.points_ego), log_time=t_ns)
            image.log(m.CompressedImage(timestamp=stamp, frame_id="CAM_FRONT", data=_image_bytes(frame.image_path),
                                        format=Path(frame.image_path).suffix.lstrip(".").lower() or "jpeg"),
                      log_time=t_ns)
            calibration.log(_calibration(m, stamp, frame.K, frame.image_size_wh), log_time=t_ns)
            gt_boxes.log(_boxes(m, stamp, "ground_truth", frame.gt_boxes, None), log_time=t_ns)
            if kf.detected is not None:
                detected.log(_boxes(m, stamp, "detected", kf.detected, DETECTION_RGB), log_time=t_ns)
            lines = [("past", "past", motion.past_xy, PAST_RGB),
                     ("ground_truth", "ground truth", np.vstack([[0, 0], motion.future_xy]), GT_RGB)]
            for i, run in enumerate(scene.runs):
                record = run.records.get(frame.sample_token)
                if record is not None and record.trajectory_xy:
                    lines.append((f"run_{i}", run.name, np.vstack([[0, 0], record.trajectory_xy]), run.rgb))
            paths.log(m.SceneUpdate(entities=[_line(m, stamp, *line) for line in lines]), log_time=t_ns)
            for run, record in scene.records_at(frame.sample_token):
                for stage, prompt, answer in stage_texts(record):
                    reasoning.log(m.Log(timestamp=stamp, level=m.LogLevel.Info, name=run.name, file=stage, line=0,
                                        message=f"{stage} prompt:\n{prompt}\n\n{stage} answer:\n{answer}"),
                                  log_time=t_ns)
                values = keyframe_scores(record)
                if values:
                    scores.log({"run": run.name, "sample_token": frame.sample_token, **values}, log_time=t_ns)
    finally:
        writer.close()
    return path


def _quaternion(m, wxyz):
    w, x, y, z = (float(v) for v in wxyz)
    return m.Quaternion(x=x, y=y, z=z, w=w)


def _pose(m, xyz, wxyz=(1.0, 0.0, 0.0, 0.0)):
    x, y, z = (float(v) for v in xyz)
    return m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=_quaternion(m, wxyz))


def _color(m, rgb, alpha: float = 1.0):
    r, g, b = rgb
    return m.Color(r=r / 255, g=g / 255, b=b / 255, a=alpha)


def _transform(m, stamp, parent: str, child: str, T: np.ndarray):
    x, y, z = (float(v) for v in T[:3, 3])
    return m.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                            translation=m.Vector3(x=x, y=y, z=z), rotation=_quaternion(m, wxyz_of(T[:3, :3])))


def _point_cloud(m, stamp, points_ego: np.ndarray):
    data = np.ascontiguousarray(points_ego[:, :4], dtype=np.float32)
    f32 = m.PackedElementFieldNumericType.Float32
    fields = [m.PackedElementField(name=name, offset=4 * i, type=f32) for i, name in enumerate(("x", "y", "z", "intensity"))]
    return m.PointCloud(timestamp=stamp, frame_id="ego", pose=_pose(m, (0, 0, 0)), point_stride=16, fields=fields,
                        data=data.tobytes())


def _image_bytes(image_path: str) -> bytes:
    with open(image_path, "rb") as f:
        data = f.read(MAX_IMAGE_BYTES + 1)
    if len(data) > MAX_IMAGE_BYTES:
        raise ValueError(f"{image_path} is over {MAX_IMAGE_BYTES >> 20} MB: not a camera image")
    return data


def _calibration(m, stamp, K: np.ndarray, size_wh):
    K = np.asarray(K, dtype=float)
    P = np.hstack([K, np.zeros((3, 1))])
    return m.CameraCalibration(timestamp=stamp, frame_id="CAM_FRONT", width=int(size_wh[0]), height=int(size_wh[1]),
                               distortion_model="plumb_bob", D=[0.0] * 5, K=K.ravel().tolist(),
                               R=np.eye(3).ravel().tolist(), P=P.ravel().tolist())


def _boxes(m, stamp, entity_id: str, boxes, rgb):
    centers, sizes, quats = box_arrays(boxes)
    cubes, texts = [], []
    for box, center, size, quat in zip(boxes, centers, sizes, quats):
        colour = rgb if rgb is not None else category_rgb(box.category)
        cubes.append(m.CubePrimitive(pose=_pose(m, center, quat), color=_color(m, colour, 0.4),
                                     size=m.Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2]))))
        texts.append(m.TextPrimitive(pose=_pose(m, center + [0, 0, size[2] / 2 + 0.3]), billboard=True,
                                     font_size=LABEL_FONT_PX, scale_invariant=True, color=_color(m, colour),
                                     text=box.category))
    entity = m.SceneEntity(timestamp=stamp, frame_id="ego", id=entity_id, cubes=cubes, texts=texts)
    return m.SceneUpdate(entities=[entity])


def _line(m, stamp, entity_id: str, name: str, xy, rgb):
    points = [m.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in path_ego_3d(xy, 0.05)]
    line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, pose=_pose(m, (0, 0, 0)), thickness=LINE_THICKNESS_M,
                           scale_invariant=False, points=points, color=_color(m, rgb))
    return m.SceneEntity(timestamp=stamp, frame_id="ego", id=entity_id, lines=[line],
                         metadata=[m.KeyValuePair(key="name", value=name)])
