"""openemma-record --out *.rrd / *.mcap: read back with rerun's own reader and the mcap reader, checked against
the dataset (entities and topics, row and message counts, a box's pose, the ego's place, the runs' names)."""
import json
from dataclasses import replace

import numpy as np
import pytest

from openemma.backbones import load_backbone
from openemma.categories import CATEGORIES
from openemma.cli.record import RecordArgs, run
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.results_file import RESULTS, ResultsFile
from openemma.planner import Planner

SCENE, FIRST, LAST = "scene-0001", 10, 12  # three keyframes with a lead car and a pedestrian in view


@pytest.fixture(scope="module")
def two_runs(demo_root, tmp_path_factory):
    """A results file with two experiments on the three keyframes: the kinematic baseline with its
    defaults and with three history images (another experiment, the same plans)."""
    ds = open_dataset(demo_root)
    tokens = ds.sample_tokens(SCENE)[FIRST:LAST + 1]
    records = [p.record for p in plan_records(ds, Planner(load_backbone("kinematic")), tokens, maps=MapLayer(ds))]
    folder = tmp_path_factory.mktemp("two-runs")
    results = ResultsFile(folder / RESULTS)
    for r in records:
        results.write(r)
        results.write(replace(r, settings={"n_images": 3}))
    results.close()
    return ds, tokens, folder


def _chunks_by_entity(path):
    from rerun.chunk import RrdReader
    chunks: dict = {}
    for chunk in RrdReader(path).store().stream().to_chunks():
        chunks.setdefault(chunk.entity_path, []).append(chunk)
    return chunks


def _column(chunk, suffix: str):
    batch = chunk.to_record_batch()
    (name,) = [n for n in batch.schema.names if n.endswith(suffix)]
    return batch.column(name).to_pylist()


def test_rrd_holds_the_scene_and_every_run(two_runs, tmp_path, capsys):
    ds, tokens, folder = two_runs
    out = run(RecordArgs(scene=SCENE, from_keyframe=FIRST, to_keyframe=LAST, dataroot=ds.dataroot, results=folder,
                         out=tmp_path / "scene.rrd"))
    assert capsys.readouterr().out.strip() == f"wrote {out} (3 keyframes, 2 runs)"
    chunks = _chunks_by_entity(out)
    for entity in ("/world/ego", "/world/ego/CAM_FRONT/image", "/world/ego/LIDAR_TOP", "/world/ego/boxes/ground_truth",
                   "/world/ego/trajectory/past", "/world/ego/trajectory/ground_truth", "/world/ego/runs/run_0",
                   "/world/ego/runs/run_1", "/scores/run_0/l2_3s_m", "/reasoning/run_1/trajectory"):
        assert sum(c.num_rows for c in chunks[entity] if not c.is_static) == 3, entity
    # the sensor's calibration is logged once, for the whole recording
    (calibration,) = chunks["/world/ego/CAM_FRONT"]
    assert calibration.is_static and calibration.num_rows == 1
    # each run's entity is named by its row name in `openemma-eval compare`
    names = {e: _column(next(c for c in chunks[e] if c.is_static), "name")[0][0]
             for e in ("/world/ego/runs/run_0", "/world/ego/runs/run_1")}
    assert names == {"/world/ego/runs/run_0": "kinematic · openemma",
                     "/world/ego/runs/run_1": "kinematic · openemma · n_images=3"}
    # a box's pose and the ego's place, against the dataset, at the middle keyframe
    frame = ds.frame(tokens[1])
    (boxes,) = chunks["/world/ego/boxes/ground_truth"]
    keyframe = _column(boxes, "keyframe")
    row = keyframe.index(1)
    centers = np.array(_column(boxes, "Boxes3D:centers")[row])
    np.testing.assert_allclose(centers, [b.center for b in frame.gt_boxes], atol=1e-4)
    half = np.array(_column(boxes, "Boxes3D:half_sizes")[row])
    np.testing.assert_allclose(half * 2, [b.wlh[[1, 0, 2]] for b in frame.gt_boxes], atol=1e-4)
    assert _column(boxes, "Boxes3D:labels")[row] == [b.category for b in frame.gt_boxes]
    (ego,) = chunks["/world/ego"]
    np.testing.assert_allclose(_column(ego, "Transform3D:translation")[_column(ego, "keyframe").index(1)][0],
                               frame.T_world_ego[:3, 3], atol=1e-3)
    (points,) = chunks["/world/ego/LIDAR_TOP"]
    assert len(_column(points, "Points3D:positions")[0]) == len(ds.frame(tokens[0]).points_ego)


def test_mcap_holds_the_scene_in_foxglove_schemas(two_runs, tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    ds, tokens, folder = two_runs
    out = run(RecordArgs(scene=SCENE, from_keyframe=FIRST, to_keyframe=LAST, dataroot=ds.dataroot, results=folder,
                         out=tmp_path / "scene.mcap"))
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: (summary.schemas[c.schema_id].name, summary.statistics.channel_message_counts[c.id])
                  for c in summary.channels.values()}
        assert topics == {
            "/tf": ("foxglove.FrameTransforms", 3), "/LIDAR_TOP": ("foxglove.PointCloud", 3),
            "/CAM_FRONT/image": ("foxglove.CompressedImage", 3), "/CAM_FRONT/calibration": ("foxglove.CameraCalibration", 3),
            "/boxes/ground_truth": ("foxglove.SceneUpdate", 3), "/trajectories": ("foxglove.SceneUpdate", 3),
            "/reasoning": ("foxglove.Log", 3 * 2 * 4),  # keyframes x runs x the method's four stages
            "/scores": ("openemma.KeyframeScores", 3 * 2)}
        protobuf, decoded, times = DecoderFactory(), {}, []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            times.append(message.log_time)
            value = json.loads(message.data) if channel.message_encoding == "json" else \
                protobuf.decoder_for(channel.message_encoding, schema)(message.data)
            decoded.setdefault(channel.topic, []).append((message.log_time, value))
    assert times == sorted(times)
    frame = ds.frame(tokens[2])
    t_ns, update = decoded["/boxes/ground_truth"][2]
    assert t_ns == frame.timestamp_us * 1000
    cube = update.entities[0].cubes[0]
    box = frame.gt_boxes[0]
    np.testing.assert_allclose([cube.pose.position.x, cube.pose.position.y, cube.pose.position.z], box.center, atol=1e-6)
    np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], box.wlh[[1, 0, 2]], atol=1e-6)
    assert np.isclose(2 * np.arctan2(cube.pose.orientation.z, cube.pose.orientation.w), box.yaw, atol=1e-6) or \
        np.isclose(abs(2 * np.arctan2(cube.pose.orientation.z, cube.pose.orientation.w) - box.yaw), 2 * np.pi, atol=1e-6)
    tf = decoded["/tf"][2][1].transforms[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "ego")
    np.testing.assert_allclose([tf.translation.x, tf.translation.y, tf.translation.z], frame.T_world_ego[:3, 3])
    lines = {e.id: e for e in decoded["/trajectories"][2][1].entities}
    assert set(lines) == {"past", "ground_truth", "run_0", "run_1"}
    assert len(lines["run_0"].lines[0].points) == 1 + len(ds.ego_motion(tokens[2]).future_xy)
    cloud = decoded["/LIDAR_TOP"][0][1]
    assert len(cloud.data) == 16 * len(ds.frame(tokens[0]).points_ego)
    scores = decoded["/scores"][0][1]
    assert scores["sample_token"] == tokens[0] and scores["l2_3s_m"] >= 0 and 0 <= scores["pdms"] <= 1


def test_the_keyframes_of_a_results_file_and_bad_requests(two_runs, tmp_path):
    ds, tokens, folder = two_runs
    out = run(RecordArgs(dataroot=ds.dataroot, results=folder, out=tmp_path / "runs.mcap"))
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}["/tf"] == 3
    with pytest.raises(ValueError, match="--scene or --results"):
        run(RecordArgs(dataroot=ds.dataroot, out=tmp_path / "x.rrd", backbone="kinematic"))
    with pytest.raises(ValueError, match="suffix says what to write"):
        run(RecordArgs(scene=SCENE, dataroot=ds.dataroot, out=tmp_path / "x.avi"))
    with pytest.raises(ValueError, match="--scene: which scene"):
        run(RecordArgs(dataroot=ds.dataroot, out=tmp_path / "x.mp4"))


@pytest.mark.models
def test_detected_boxes_are_their_own_entity(demo_root, tmp_path):
    out = run(RecordArgs(scene=SCENE, from_keyframe=FIRST, to_keyframe=FIRST, dataroot=demo_root, detected_boxes=True,
                         out=tmp_path / "detected.rrd"))
    (detected,) = _chunks_by_entity(out)["/world/ego/boxes/detected"]
    labels = _column(detected, "Boxes3D:labels")[0]
    assert labels and set(labels) <= CATEGORIES.keys()  # the detector found something, named as nuScenes does
