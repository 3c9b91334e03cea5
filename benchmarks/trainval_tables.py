"""Writes nuScenes tables with v1.0-trainval's row counts (or a fraction of them), for timing a dataset open.

The rows have trainval's shape: 850 scenes of about 40 keyframes, every channel's sample_data chain
(LIDAR_TOP at 20 Hz, six cameras at 12 Hz, radars filling up to the real total), one ego pose per
sample_data, instances tracked over consecutive keyframes, files laid out and indented as the real
JSON. No image or point cloud is written, except with `--frame-files`: the real sample's CAM_FRONT
image and LiDAR sweep copied to the first scene's keyframes, so that its frames can be shown.

    python benchmarks/trainval_tables.py OUT [--fraction 1.0] [--frame-files ../shared/nuscenes-real-sample]
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import sys

import numpy as np
from PIL import Image

VERSION = "v1.0-trainval"
ROWS = {"scene": 850, "sample": 34_149, "sample_data": 2_631_083, "sample_annotation": 1_166_187,
        "instance": 64_386, "log": 68}
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_FRONT_LEFT")
RADARS = ("RADAR_FRONT", "RADAR_FRONT_LEFT", "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT", "RADAR_BACK_RIGHT")
LIDAR_PER_KEYFRAME, CAMERA_PER_KEYFRAME = 10, 6  # 20 Hz and 12 Hz against 2 Hz keyframes
LOCATIONS = ("boston-seaport", "singapore-onenorth", "singapore-hollandvillage", "singapore-queenstown")
CATEGORIES = ("human.pedestrian.adult", "human.pedestrian.child", "human.pedestrian.wheelchair",
              "human.pedestrian.stroller", "human.pedestrian.personal_mobility", "human.pedestrian.police_officer",
              "human.pedestrian.construction_worker", "animal", "vehicle.car", "vehicle.motorcycle",
              "vehicle.bicycle", "vehicle.bus.bendy", "vehicle.bus.rigid", "vehicle.truck", "vehicle.construction",
              "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.trailer",
              "movable_object.barrier", "movable_object.trafficcone", "movable_object.pushable_pullable",
              "movable_object.debris", "static_object.bicycle_rack")
K = [[1266.417203046554, 0.0, 816.2670197447984], [0.0, 1266.417203046554, 491.50706579294757], [0.0, 0.0, 1.0]]


class Tokens:
    """Random 32-hex tokens, drawn in blocks (uuid4 per row is the slow part of writing millions)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.block: list[str] = []

    def __call__(self) -> str:
        if not self.block:
            hexes = self.rng.bytes(16 * 65536).hex()
            self.block = [hexes[i:i + 32] for i in range(0, len(hexes), 32)]
        return self.block.pop()


def _obj(fields: dict) -> str:
    return "  {\n" + ",\n".join(f"    {json.dumps(k)}: {json.dumps(v)}" for k, v in fields.items()) + "\n  }"


class TableFile:
    """One table written row by row as the real files are (a list of indented objects)."""

    def __init__(self, folder: str, name: str):
        self.fh = open(os.path.join(folder, name + ".json"), "w")  # noqa: SIM115 - open across many add() calls
        self.fh.write("[\n")
        self.n = 0

    def add(self, text: str) -> None:
        self.fh.write((",\n" if self.n else "") + text)
        self.n += 1

    def close(self) -> None:
        self.fh.write("\n]")
        self.fh.close()


def _split(total: int, parts: int) -> list[int]:
    return [total // parts + (i < total % parts) for i in range(parts)]


def write_tables(out: str, fraction: float = 1.0, seed: int = 0) -> dict[str, int]:
    """Write every table of a trainval-sized version under `out/v1.0-trainval/`; returns the row counts."""
    token = Tokens(seed)
    rng = np.random.default_rng(seed + 1)
    n = {k: max(1, round(v * fraction)) for k, v in ROWS.items()}
    n["log"] = min(ROWS["log"], max(len(LOCATIONS), n["log"]))
    folder = os.path.join(out, VERSION)
    os.makedirs(folder, exist_ok=True)
    os.makedirs(os.path.join(out, "maps"), exist_ok=True)

    def small(name: str, rows: list[dict]) -> None:
        with open(os.path.join(folder, name + ".json"), "w") as fh:
            json.dump(rows, fh, indent=2)

    categories = [{"token": token(), "name": c, "description": c} for c in CATEGORIES]
    small("category", categories)
    small("attribute", [{"token": token(), "name": a, "description": a} for a in (
        "vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
        "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving")])
    small("visibility", [{"token": str(i + 1), "level": lv, "description": lv}
                         for i, lv in enumerate(("v0-40", "v40-60", "v60-80", "v80-100"))])
    sensors = {ch: token() for ch in (*CAMERAS, *RADARS, "LIDAR_TOP")}
    small("sensor", [{"token": t, "channel": ch, "modality": "camera" if ch.startswith("CAM") else
                      "radar" if ch.startswith("RADAR") else "lidar"} for ch, t in sensors.items()])
    logs = [{"token": token(), "logfile": f"n015-log-{i:03d}", "vehicle": "n015", "date_captured": "2018-07-24",
             "location": LOCATIONS[i % len(LOCATIONS)]} for i in range(n["log"])]
    small("log", logs)
    maps = []
    for j, location in enumerate(LOCATIONS):
        filename = f"maps/{token()}.png"
        Image.fromarray(np.zeros((20, 20), np.uint8)).save(os.path.join(out, filename))
        maps.append({"category": "semantic_prior", "token": token(), "filename": filename,
                     "log_tokens": [g["token"] for i, g in enumerate(logs) if i % len(LOCATIONS) == j]})
    small("map", maps)

    files = {t: TableFile(folder, t) for t in ("calibrated_sensor", "scene", "sample", "sample_data", "ego_pose",
                                               "sample_annotation", "instance")}
    keyframes_per_scene = _split(n["sample"], n["scene"])
    ann_per_scene = _split(n["sample_annotation"], n["scene"])
    instances_per_scene = _split(n["instance"], n["scene"])
    lidar_cam_rows = n["sample"] * (LIDAR_PER_KEYFRAME + CAMERA_PER_KEYFRAME * len(CAMERAS))
    radar_per_scene = _split(max(0, n["sample_data"] - lidar_cam_rows), n["scene"])
    progress = 0
    for s, n_key in enumerate(keyframes_per_scene):
        log = logs[s % len(logs)]
        t0 = 1_532_402_927_000_000 + s * 3_600_000_000
        cs = {}
        for ch, st in sensors.items():
            cs[ch] = token()
            files["calibrated_sensor"].add(_obj({
                "token": cs[ch], "sensor_token": st, "translation": [1.7, 0.0, 1.5],
                "rotation": [0.5, -0.5, 0.5, -0.5], "camera_intrinsic": K if ch.startswith("CAM") else []}))
        samples = [token() for _ in range(n_key)]
        sample_t = [t0 + 500_000 * k for k in range(n_key)]
        scene_token = token()
        files["scene"].add(_obj({"token": scene_token, "log_token": log["token"], "nbr_samples": n_key,
                                 "first_sample_token": samples[0], "last_sample_token": samples[-1],
                                 "name": f"scene-{s + 1:04d}", "description": "generated, trainval-sized"}))
        for k, tok in enumerate(samples):
            files["sample"].add(_obj({"token": tok, "timestamp": sample_t[k],
                                      "prev": samples[k - 1] if k else "",
                                      "next": samples[k + 1] if k + 1 < n_key else "", "scene_token": scene_token}))
        heading0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(300, 1500, 2)
        per_channel = {"LIDAR_TOP": LIDAR_PER_KEYFRAME * n_key, **{c: CAMERA_PER_KEYFRAME * n_key for c in CAMERAS},
                       **dict(zip(RADARS, _split(radar_per_scene[s], len(RADARS))))}
        for ch, rows in per_channel.items():
            step = max(1, rows // n_key)
            sd_tokens = [token() for _ in range(rows)]
            for r in range(rows):
                key = r % step == step - 1 and r // step < n_key
                k = min(n_key - 1, r // step)
                t = (sample_t[k] - (0 if key else (step - 1 - r % step) * 500_000 // step + 1)
                     if r < step * n_key else sample_t[-1] + 1_000 * (r - step * n_key + 1))
                dt_s = (t - t0) * 1e-6
                x, y = xy0 + 8.0 * dt_s * np.array([np.cos(heading0), np.sin(heading0)])
                half = (heading0 + 0.01 * dt_s) / 2
                files["ego_pose"].add(_obj({"token": sd_tokens[r], "timestamp": t,
                                            "rotation": [np.cos(half), 0.0, 0.0, np.sin(half)],
                                            "translation": [float(x), float(y), 0.0]}))
                folder_kind = "samples" if key else "sweeps"
                ext = "jpg" if ch.startswith("CAM") else "pcd" if ch.startswith("RADAR") else "pcd.bin"
                files["sample_data"].add(_obj({
                    "token": sd_tokens[r], "sample_token": samples[k], "ego_pose_token": sd_tokens[r],
                    "calibrated_sensor_token": cs[ch], "timestamp": t,
                    "fileformat": "jpg" if ext == "jpg" else "pcd", "is_key_frame": bool(key),
                    "height": 900 if ext == "jpg" else 0, "width": 1600 if ext == "jpg" else 0,
                    "filename": f"{folder_kind}/{ch}/{log['logfile']}__{ch}__{t}.{ext}",
                    "prev": sd_tokens[r - 1] if r else "", "next": sd_tokens[r + 1] if r + 1 < rows else ""}))
        lengths = _split(ann_per_scene[s], instances_per_scene[s])
        for length in lengths:
            length = min(length, n_key)
            start = int(rng.integers(0, n_key - length + 1))
            inst, anns = token(), [token() for _ in range(length)]
            cat = categories[int(rng.integers(len(categories)))]["token"]
            files["instance"].add(_obj({"token": inst, "category_token": cat, "nbr_annotations": length,
                                        "first_annotation_token": anns[0], "last_annotation_token": anns[-1]}))
            p0, v = xy0 + rng.uniform(-60, 60, 2), rng.uniform(-8, 8, 2)
            for j, ann in enumerate(anns):
                p = p0 + v * 0.5 * j
                files["sample_annotation"].add(_obj({
                    "token": ann, "sample_token": samples[start + j], "instance_token": inst,
                    "visibility_token": str(int(rng.integers(1, 5))), "attribute_tokens": [],
                    "translation": [float(p[0]), float(p[1]), 1.0], "size": [1.9, 4.6, 1.7],
                    "rotation": [0.9238795325112867, 0.0, 0.0, 0.3826834323650898],
                    "prev": anns[j - 1] if j else "", "next": anns[j + 1] if j + 1 < length else "",
                    "num_lidar_pts": int(rng.integers(0, 200)), "num_radar_pts": 0}))
        done = (s + 1) * 100 // len(keyframes_per_scene)
        if done >= progress + 10:
            progress = done
            print(f"  tables {done} %", file=sys.stderr, flush=True)
    counts = {t: f.n for t, f in files.items()}
    for f in files.values():
        f.close()
    return counts


def copy_frame_files(out: str, source_root: str, n_keyframes: int = 40) -> int:
    """Copy the real sample's CAM_FRONT image and LiDAR sweep to the first scene's keyframe files."""
    image = glob.glob(os.path.join(source_root, "samples", "CAM_FRONT", "*.jpg"))[0]
    lidar = glob.glob(os.path.join(source_root, "samples", "LIDAR_TOP", "*.pcd.bin"))[0]
    with open(os.path.join(out, VERSION, "sample_data.json"), "rb") as fh:
        head = fh.read(64 << 20).decode(errors="ignore")
    wanted = [f for f in (line.split('"')[3] for line in head.splitlines() if '"filename"' in line)
              if f.startswith(("samples/CAM_FRONT/", "samples/LIDAR_TOP/"))]
    for name in wanted[:2 * n_keyframes]:
        os.makedirs(os.path.dirname(os.path.join(out, name)), exist_ok=True)
        shutil.copyfile(image if name.endswith(".jpg") else lidar, os.path.join(out, name))
    return len(wanted[:2 * n_keyframes])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--fraction", type=float, default=1.0, help="of trainval's row counts (1.0: the real ones)")
    ap.add_argument("--frame-files", default=None, help="a dataroot whose CAM_FRONT and LIDAR_TOP files to copy")
    args = ap.parse_args()
    counts = write_tables(args.out, args.fraction)
    if args.frame_files:
        counts["frame_files"] = copy_frame_files(args.out, args.frame_files)
    print(json.dumps(counts, sort_keys=True))


if __name__ == "__main__":
    main()
