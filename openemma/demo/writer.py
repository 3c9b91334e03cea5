"""Write a dataroot in nuScenes format (all 13 tables) that the official devkit loads.

Used by the synthetic demo dataset and by tests that need a small dataroot with known poses.
Records are linked the way the devkit expects: `prev`/`next` are "" at the ends, every log is
covered by a map record whose PNG mask exists, each sample lists its annotations.
"""
from __future__ import annotations

import hashlib
import json
import os
from collections import defaultdict

import numpy as np
from PIL import Image

from openemma.categories import CATEGORIES

VISIBILITY = [("1", "v0-40", "0-40% visible"), ("2", "v40-60", "40-60% visible"),
              ("3", "v60-80", "60-80% visible"), ("4", "v80-100", "80-100% visible")]
ATTRIBUTES = ["vehicle.moving", "vehicle.stopped", "vehicle.parked", "pedestrian.moving",
              "pedestrian.standing", "cycle.with_rider"]


class NuScenesWriter:
    """Accumulates records and writes `dataroot/version/*.json` plus the map masks."""

    def __init__(self, dataroot: str, version: str = "v1.0-mini", seed: int = 0):
        self.dataroot, self.version = dataroot, version
        self._salt = f"{version}/{seed}"
        self._count = 0
        self.tables: dict[str, list[dict]] = defaultdict(list)
        self._by_token: dict[str, dict] = {}
        self._last_sd: dict[tuple[str, str], dict] = {}  # (scene token, channel) -> last sample_data
        self._last_ann: dict[str, dict] = {}  # instance token -> last annotation
        self.category_token = {name: self.token() for name in CATEGORIES}
        for name, desc in CATEGORIES.items():
            self.tables["category"].append({"token": self.category_token[name], "name": name,
                                            "description": desc})
        for tok, level, desc in VISIBILITY:
            self.tables["visibility"].append({"token": tok, "level": level, "description": desc})
        self.attribute_token = {name: self.token() for name in ATTRIBUTES}
        for name, tok in self.attribute_token.items():
            self.tables["attribute"].append({"token": tok, "name": name, "description": name})
        self.sensor_token: dict[str, str] = {}

    def token(self) -> str:
        """A deterministic 32-hex token (same seed -> same tokens)."""
        self._count += 1
        return hashlib.md5(f"{self._salt}/{self._count}".encode()).hexdigest()

    def _add(self, table: str, record: dict) -> str:
        self.tables[table].append(record)
        self._by_token[record["token"]] = record
        return record["token"]

    # --- static records ----------------------------------------------------------------------
    def add_sensor(self, channel: str, modality: str) -> str:
        tok = self.token()
        self.sensor_token[channel] = tok
        self.tables["sensor"].append({"token": tok, "channel": channel, "modality": modality})
        return tok

    def add_calibrated_sensor(self, channel: str, translation, rotation_wxyz, K=None) -> str:
        tok = self.token()
        self.tables["calibrated_sensor"].append({
            "token": tok, "sensor_token": self.sensor_token[channel], "translation": [float(v) for v in translation],
            "rotation": [float(v) for v in rotation_wxyz],
            "camera_intrinsic": [] if K is None else np.asarray(K, float).tolist()})
        return tok

    def add_log(self, logfile: str, location: str, vehicle: str = "synthetic", date: str = "2026-01-01") -> str:
        tok = self.token()
        self.tables["log"].append({"token": tok, "logfile": logfile, "vehicle": vehicle,
                                   "date_captured": date, "location": location})
        return tok

    def add_scene(self, name: str, description: str, log_token: str) -> str:
        tok = self.token()
        self._add("scene", {"token": tok, "log_token": log_token, "nbr_samples": 0,
                                     "first_sample_token": "", "last_sample_token": "",
                                     "name": name, "description": description})
        return tok

    # --- time-varying records ----------------------------------------------------------------
    def add_sample(self, scene_token: str, timestamp_us: int) -> str:
        tok = self.token()
        scene = self._by_token[scene_token]
        prev = scene["last_sample_token"]
        record = {"token": tok, "timestamp": int(timestamp_us), "scene_token": scene_token, "prev": prev,
                  "next": "", "anns": []}
        if prev:
            self._by_token[prev]["next"] = tok
        else:
            scene["first_sample_token"] = tok
        scene["last_sample_token"] = tok
        scene["nbr_samples"] += 1
        self._add("sample", record)
        return tok

    def add_sample_data(self, scene_token: str, sample_token: str, channel: str, calibrated_sensor_token: str,
                        timestamp_us: int, ego_translation, ego_rotation_wxyz, filename: str,
                        is_key_frame: bool, width: int = 0, height: int = 0) -> str:
        """A sensor reading with its own ego pose; non-keyframes attach to the next sample as in nuScenes."""
        tok = self.token()
        self.tables["ego_pose"].append({"token": tok, "timestamp": int(timestamp_us),
                                        "rotation": [float(v) for v in ego_rotation_wxyz],
                                        "translation": [float(v) for v in ego_translation]})
        prev = self._last_sd.get((scene_token, channel))
        ext = filename.rsplit(".", 1)[-1] if not filename.endswith(".pcd.bin") else "pcd"
        record = {"token": tok, "sample_token": sample_token, "ego_pose_token": tok,
                  "calibrated_sensor_token": calibrated_sensor_token, "timestamp": int(timestamp_us),
                  "fileformat": ext, "is_key_frame": bool(is_key_frame), "height": int(height),
                  "width": int(width), "filename": filename, "prev": prev["token"] if prev else "", "next": ""}
        if prev:
            prev["next"] = tok
        self._last_sd[(scene_token, channel)] = record
        self.tables["sample_data"].append(record)
        return tok

    def add_instance(self, category: str) -> str:
        tok = self.token()
        self._add("instance", {"token": tok, "category_token": self.category_token[category],
                                        "nbr_annotations": 0, "first_annotation_token": "",
                                        "last_annotation_token": ""})
        return tok

    def add_annotation(self, sample_token: str, instance_token: str, translation, size_wlh, rotation_wxyz,
                       num_lidar_pts: int = 0, visibility: str = "4", attributes: tuple[str, ...] = ()) -> str:
        tok = self.token()
        inst = self._by_token[instance_token]
        prev = self._last_ann.get(instance_token)
        record = {"token": tok, "sample_token": sample_token, "instance_token": instance_token,
                  "visibility_token": visibility,
                  "attribute_tokens": [self.attribute_token[a] for a in attributes],
                  "translation": [float(v) for v in translation], "size": [float(v) for v in size_wlh],
                  "rotation": [float(v) for v in rotation_wxyz], "prev": prev["token"] if prev else "",
                  "next": "", "num_lidar_pts": int(num_lidar_pts), "num_radar_pts": 0}
        if prev:
            prev["next"] = tok
        else:
            inst["first_annotation_token"] = tok
        inst["last_annotation_token"] = tok
        inst["nbr_annotations"] += 1
        self._last_ann[instance_token] = record
        self.tables["sample_annotation"].append(record)
        self._by_token[sample_token]["anns"].append(tok)
        return tok

    # --- output --------------------------------------------------------------------------------
    def write(self, map_size_px: int = 64) -> str:
        """Write every table (the sample table without our helper field) and one map mask."""
        table_root = os.path.join(self.dataroot, self.version)
        os.makedirs(os.path.join(self.dataroot, "maps"), exist_ok=True)
        os.makedirs(table_root, exist_ok=True)
        map_token = self.token()
        map_file = f"maps/{map_token}.png"
        Image.fromarray(np.full((map_size_px, map_size_px), 255, np.uint8)).save(os.path.join(self.dataroot, map_file))
        self.tables["map"] = [{"category": "semantic_prior", "token": map_token, "filename": map_file,
                               "log_tokens": [log["token"] for log in self.tables["log"]]}]
        for name in ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
                     "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map"):
            records = self.tables[name]
            if name == "sample":
                records = [{k: v for k, v in r.items() if k != "anns"} for r in records]
            with open(os.path.join(table_root, f"{name}.json"), "w") as fh:
                json.dump(records, fh, indent=0)
        return self.dataroot
