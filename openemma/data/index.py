"""A compact index of the nuScenes rows this project reads, built once per dataroot and version.

The devkit loads every table into Python dicts: on v1.0-trainval about 35 s and more than 8 GB
before the first frame. A frame needs a few rows of six tables, so the index keeps only those
(scenes, keyframes, every CAM_FRONT and LIDAR_TOP sample_data with its ego pose and prev/next chain,
calibrations, annotations with instance, category, visibility and the devkit's velocity) as numpy
arrays that open memory-mapped. It lives under `cache_root()/index/<dataset_id>/`, never inside the
dataroot (which may be read-only), with a manifest of the tables' sizes and modification times: a
changed table rebuilds it. A file lock keeps two processes from building it at once.

A damaged index rebuilds too, saying which file was wrong (one line on stderr). The build writes each
array's size, header (dtype, shape) and SHA-256 into meta.json, whose first line is the SHA-256 of the
rest. Every open checks meta.json whole and that each array file is there with its size and header (a
few system calls per file); an array's bytes are read and hashed again only when its stat (size,
mtime, ctime, inode) differs from the one recorded in verified.json when they last matched, or its
ctime is not older than that record (a change within the clock's last tick). Any write through the
filesystem sets ctime, even when mtime is set back with os.utime, so a warm open reads no array while
every such change is caught at the next open. Not caught: damage below the filesystem that changes no
stat (a failing disk), a change while a process has the index open (seen from its next open), and a
hand-made meta.json. Deleting verified.json makes the next open hash every file.
"""
from __future__ import annotations

import hashlib
import json
import mmap
import os
import re
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
from filelock import FileLock
from tqdm import tqdm

from openemma.data.errors import DatasetError
from openemma.paths import cache_root, dataset_id, write_bytes_whole, write_text_whole

FORMAT = 3  # bump when the arrays or their meaning change: older indexes are rebuilt
READ_TABLES = ("category", "instance", "sensor", "calibrated_sensor", "log", "scene", "sample",
               "sample_data", "ego_pose", "sample_annotation")
CAMERA = "CAM_FRONT"
LIDAR = "LIDAR_TOP"
MAX_TIME_DIFF_S = 1.5  # the devkit's `box_velocity` default
CHUNK_BYTES = 32 << 20  # big tables decode in pieces of about this size, so a build never holds a whole table
_ROW_END = re.compile(rb"\}\s*,")
_NON_SPACE = re.compile(rb"\S")
HASH_CHUNK_BYTES = 8 << 20  # an array file is hashed in pieces of this size, never read whole
MAX_JSON_BYTES = 256 << 20  # meta.json of trainval is about 0.2 MB; a bigger file is not one the build wrote
VERIFIED = "verified.json"  # each array file's stat when its bytes last matched the build's SHA-256
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


class _Category(msgspec.Struct):
    token: str
    name: str


class _Instance(msgspec.Struct):
    token: str
    category_token: str


class _Sensor(msgspec.Struct):
    token: str
    channel: str


class _Calibration(msgspec.Struct):
    token: str
    sensor_token: str
    translation: list[float]
    rotation: list[float]
    camera_intrinsic: list[list[float]] = msgspec.field(default_factory=list)


class _Log(msgspec.Struct):
    token: str
    location: str = ""


class _Scene(msgspec.Struct):
    token: str
    name: str
    log_token: str
    first_sample_token: str
    description: str = ""


class _Sample(msgspec.Struct):
    token: str
    next: str
    timestamp: int


class _SampleData(msgspec.Struct):
    token: str
    sample_token: str
    ego_pose_token: str
    calibrated_sensor_token: str
    timestamp: int
    filename: str
    is_key_frame: bool
    prev: str
    next: str = ""
    width: int | None = 0
    height: int | None = 0


class _EgoPose(msgspec.Struct):
    token: str
    translation: list[float]
    rotation: list[float]


class _Annotation(msgspec.Struct):
    token: str
    sample_token: str
    instance_token: str
    translation: list[float]
    size: list[float]
    rotation: list[float]
    prev: str
    next: str
    visibility_token: str | None = None
    num_lidar_pts: int = -1


def index_dir(dataroot: str, version: str) -> Path:
    return cache_root() / "index" / dataset_id(dataroot, version)


def _table_path(dataroot: str, version: str, table: str) -> str:
    return os.path.join(dataroot, version, table + ".json")


def _manifest(dataroot: str, version: str) -> dict:
    tables = {}
    for t in READ_TABLES:
        st = os.stat(_table_path(dataroot, version, t))
        tables[t] = [st.st_size, st.st_mtime_ns]
    return {"format": FORMAT, "dataroot": dataroot, "version": version, "tables": tables}


def _damaged(path: str, why: str) -> DatasetError:
    return DatasetError(f"the nuScenes table {path} is damaged or truncated ({why}); "
                        "download or extract it again")


def _rows(path: str, row_type: type, progress: tqdm) -> Iterator[list]:
    """The rows of one table as `row_type` structs, a piece of about CHUNK_BYTES at a time."""
    decoder = msgspec.json.Decoder(list[row_type])
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise _damaged(path, "empty file")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            start, end = data.find(b"["), data.rfind(b"]")
            if start < 0 or end < start or data[:start].strip() or data[end + 1:].strip():
                raise _damaged(path, "not a JSON list")
            pos, step = start + 1, CHUNK_BYTES
            progress.update(pos)
            while _NON_SPACE.search(data, pos, end):
                cut = _ROW_END.search(data, min(pos + step, end), end) if pos + step < end else None
                stop, resume = (cut.start() + 1, cut.end()) if cut else (end, end)
                try:
                    rows = decoder.decode(b"[" + data[pos:stop] + b"]")
                except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                    if cut is None:  # the whole rest of the table does not decode
                        raise _damaged(path, str(exc)) from None
                    step *= 2  # the cut fell inside a string: take a longer piece (at most doubling the work)
                    continue
                progress.update(resume - pos)
                yield rows
                pos, step = resume, CHUNK_BYTES
            progress.update(size - pos)


def _all_rows(path: str, row_type: type, progress: tqdm) -> list:
    return [r for rows in _rows(path, row_type, progress) for r in rows]


def _token_array(tokens: list[str]) -> np.ndarray:
    return np.array(tokens, dtype=np.bytes_) if tokens else np.zeros(0, "S32")


def _lookup(sorted_tokens: np.ndarray, order: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Row of each wanted token in the table whose tokens, sorted by `order`, are `sorted_tokens`; -1 if absent."""
    if not len(sorted_tokens):
        return np.full(len(wanted), -1, np.int64)
    pos = np.minimum(np.searchsorted(sorted_tokens, wanted), len(sorted_tokens) - 1)
    return np.where(sorted_tokens[pos] == wanted, order[pos], -1)


def _build(dataroot: str, version: str, out: Path) -> None:
    paths = {t: _table_path(dataroot, version, t) for t in READ_TABLES}
    total = sum(os.path.getsize(p) for p in paths.values())
    with tqdm(total=total, unit="B", unit_scale=True, file=sys.stderr, mininterval=0.5,
              desc=f"indexing nuScenes {version} (once)") as progress:
        arrays, meta = _build_arrays(paths, progress)
    tmp = out / f"build-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, arr in arrays.items():
        np.save(tmp / f"{name}.npy", np.ascontiguousarray(arr))
    for f in tmp.iterdir():  # readers that still map the old files keep their inodes
        os.replace(f, out / f.name)
    tmp.rmdir()
    # hashed where they lie, after the renames (which set ctime), so that verified.json is newer than every file
    specs, seen = {}, {}
    for name, arr in arrays.items():
        path = out / f"{name}.npy"
        with open(path, "rb") as fh:
            st, digest = os.fstat(fh.fileno()), _sha256(fh)
        specs[name] = {"dtype": arr.dtype.str, "shape": list(arr.shape), "fortran": False, "bytes": st.st_size,
                       "sha256": digest}
        seen[name] = _stat_key(st, digest)
    _write_meta(out, {**meta, "arrays": specs})
    _record_verified(out, seen)


def _build_arrays(paths: dict[str, str], progress: tqdm) -> tuple[dict[str, np.ndarray], dict]:
    categories = _all_rows(paths["category"], _Category, progress)
    category_row = {c.token: i for i, c in enumerate(categories)}
    instances = _all_rows(paths["instance"], _Instance, progress)
    instance_row = {r.token: i for i, r in enumerate(instances)}
    instance_category = np.array([category_row.get(r.category_token, -1) for r in instances], np.int32)
    channel = {s.token: s.channel for s in _all_rows(paths["sensor"], _Sensor, progress)}
    calibrations = _all_rows(paths["calibrated_sensor"], _Calibration, progress)
    cs_row = {c.token: i for i, c in enumerate(calibrations)}
    cs_channel = [channel.get(c.sensor_token, "") for c in calibrations]
    cs_intrinsic = np.full((len(calibrations), 3, 3), np.nan)
    for i, c in enumerate(calibrations):
        if c.camera_intrinsic:
            cs_intrinsic[i] = np.array(c.camera_intrinsic, dtype=float)
    location = {r.token: r.location for r in _all_rows(paths["log"], _Log, progress)}
    scenes = _all_rows(paths["scene"], _Scene, progress)
    samples = _all_rows(paths["sample"], _Sample, progress)
    next_of = {s.token: s.next for s in samples}
    timestamp_of = {s.token: s.timestamp for s in samples}

    # keyframes in scene order, each scene's in time order (its `next` chain)
    sample_tokens, scene_meta = [], []
    for s in scenes:
        first, token = len(sample_tokens), s.first_sample_token
        while token:
            sample_tokens.append(token)
            token = next_of.get(token, "")
        scene_meta.append({"name": s.name, "token": s.token, "description": s.description,
                           "location": location.get(s.log_token, ""), "first": first,
                           "count": len(sample_tokens) - first})
    sample_row = {t: i for i, t in enumerate(sample_tokens)}
    sample_scene = np.repeat(np.arange(len(scenes), dtype=np.int32), [m["count"] for m in scene_meta])

    # sample_data: every CAM_FRONT frame (12 Hz on nuScenes' car) and every LIDAR_TOP sweep (20 Hz)
    sample_cam = np.full(len(sample_tokens), -1, np.int32)
    sample_lidar = np.full(len(sample_tokens), -1, np.int32)
    kept = {"token": [], "prev": [], "next": [], "key": [], "pose": [], "cs": [], "t": [], "file": [], "wh": []}
    for rows in _rows(paths["sample_data"], _SampleData, progress):
        for r in rows:
            cs = cs_row.get(r.calibrated_sensor_token, -1)
            ch = cs_channel[cs] if cs >= 0 else ""
            if ch != LIDAR and ch != CAMERA:
                continue
            if r.is_key_frame and r.sample_token in sample_row:  # as the devkit, the last one of a channel wins
                (sample_cam if ch == CAMERA else sample_lidar)[sample_row[r.sample_token]] = len(kept["t"])
            kept["token"].append(r.token)
            kept["prev"].append(r.prev)
            kept["next"].append(r.next)
            kept["key"].append(r.is_key_frame)
            kept["pose"].append(r.ego_pose_token)
            kept["cs"].append(cs)
            kept["t"].append(r.timestamp)
            kept["file"].append(r.filename.encode())
            kept["wh"].append((r.width or 0, r.height or 0))
    sd_tokens = _token_array(kept["token"])
    sd_order = np.argsort(sd_tokens, kind="stable")
    sd_prev = _lookup(sd_tokens[sd_order], sd_order, _token_array(kept["prev"])).astype(np.int32)
    sd_next = _lookup(sd_tokens[sd_order], sd_order, _token_array(kept["next"])).astype(np.int32)
    file_offsets = np.zeros(len(kept["file"]) + 1, np.int64)
    file_offsets[1:] = np.cumsum([len(f) for f in kept["file"]])
    file_blob = np.frombuffer(b"".join(kept["file"]), np.uint8)

    pose_of = {t: i for i, t in enumerate(kept["pose"])}
    sd_translation = np.full((len(pose_of), 3), np.nan)
    sd_rotation = np.full((len(pose_of), 4), np.nan)
    for rows in _rows(paths["ego_pose"], _EgoPose, progress):
        for r in rows:
            i = pose_of.get(r.token)
            if i is not None:
                sd_translation[i], sd_rotation[i] = r.translation, r.rotation
    pose_index = np.array([pose_of[t] for t in kept["pose"]], np.int64)
    missing = np.isnan(sd_translation[pose_index, 0]) if len(pose_index) else np.zeros(0, bool)
    if missing.any():
        raise _damaged(paths["ego_pose"], f"{int(missing.sum())} ego poses that sample_data names are not there")

    anns = {k: [] for k in ("token", "sample", "instance", "vis", "t", "size", "rot", "prev", "next", "pts", "ts")}
    for rows in _rows(paths["sample_annotation"], _Annotation, progress):
        anns["token"] += [r.token for r in rows]
        anns["sample"].append(np.array([sample_row.get(r.sample_token, -1) for r in rows], np.int64))
        anns["instance"].append(np.array([instance_row.get(r.instance_token, -1) for r in rows], np.int64))
        anns["vis"] += [str(r.visibility_token or "") for r in rows]
        anns["t"].append(np.array([r.translation for r in rows], float).reshape(-1, 3))
        anns["size"].append(np.array([r.size for r in rows], float).reshape(-1, 3))
        anns["rot"].append(np.array([r.rotation for r in rows], float).reshape(-1, 4))
        anns["prev"] += [r.prev for r in rows]
        anns["next"] += [r.next for r in rows]
        anns["pts"].append(np.array([r.num_lidar_pts for r in rows], np.int32))
        anns["ts"].append(np.array([timestamp_of.get(r.sample_token, -1) for r in rows], np.int64))
    ann_token = _token_array(anns["token"])
    def cat(key: str, shape) -> np.ndarray:
        return np.concatenate(anns[key]) if anns[key] else np.zeros(shape)

    ann_sample, ann_instance = cat("sample", 0).astype(np.int64), cat("instance", 0).astype(np.int64)
    ann_t, ann_size, ann_rot, ann_pts = cat("t", (0, 3)), cat("size", (0, 3)), cat("rot", (0, 4)), cat("pts", 0)
    visibilities = sorted(set(anns["vis"]))
    vis_row = {v: i for i, v in enumerate(visibilities)}
    ann_vis = np.array([vis_row[v] for v in anns["vis"]], np.int16)
    ann_velocity = _velocities(ann_token, ann_t, cat("ts", 0).astype(np.int64), _token_array(anns["prev"]),
                               _token_array(anns["next"]))

    # annotations grouped by keyframe, in table order within one (the devkit's `sample["anns"]`)
    keep = np.flatnonzero(ann_sample >= 0)
    by_sample = keep[np.argsort(ann_sample[keep], kind="stable")]
    ann_start = np.zeros(len(sample_tokens) + 1, np.int64)
    ann_start[1:] = np.cumsum(np.bincount(ann_sample[keep], minlength=len(sample_tokens)))
    ann_category = np.where(ann_instance >= 0, instance_category[np.maximum(ann_instance, 0)], -1)

    arrays = {
        "sample_token": _token_array(sample_tokens), "sample_scene": sample_scene,
        "sample_cam": sample_cam, "sample_lidar": sample_lidar, "sample_ann_start": ann_start,
        "sd_timestamp_us": np.array(kept["t"], np.int64), "sd_translation": sd_translation[pose_index],
        "sd_rotation": sd_rotation[pose_index], "sd_cs": np.array(kept["cs"], np.int32), "sd_prev": sd_prev,
        "sd_next": sd_next, "sd_is_key": np.array(kept["key"], bool),
        "sd_wh": np.array(kept["wh"], np.int32).reshape(-1, 2), "sd_file_offsets": file_offsets,
        "sd_file_blob": file_blob,
        "cs_translation": np.array([c.translation for c in calibrations], float).reshape(-1, 3),
        "cs_rotation": np.array([c.rotation for c in calibrations], float).reshape(-1, 4),
        "cs_intrinsic": cs_intrinsic,
        "ann_token": ann_token[by_sample], "ann_instance": ann_instance[by_sample].astype(np.int32),
        "ann_category": ann_category[by_sample].astype(np.int32), "ann_visibility": ann_vis[by_sample],
        "ann_translation": ann_t[by_sample], "ann_size": ann_size[by_sample], "ann_rotation": ann_rot[by_sample],
        "ann_velocity": ann_velocity[by_sample], "ann_num_lidar_pts": ann_pts[by_sample].astype(np.int32),
        "instance_token": _token_array([r.token for r in instances]),
    }
    meta = {"format": FORMAT, "scenes": scene_meta, "categories": [c.name for c in categories],
            "visibilities": visibilities}
    return arrays, meta


def _velocities(token: np.ndarray, translation: np.ndarray, timestamp_us: np.ndarray, prev: np.ndarray,
                next_: np.ndarray) -> np.ndarray:
    """(N, 3) world velocity of each annotation, m/s, with the devkit's `box_velocity` arithmetic:
    centred difference of the neighbours where both exist, else one-sided; NaN alone or over the time limit."""
    order = np.argsort(token, kind="stable")
    first, last = _lookup(token[order], order, prev), _lookup(token[order], order, next_)
    has_prev, has_next = first >= 0, last >= 0
    rows = np.arange(len(token))
    first, last = np.where(has_prev, first, rows), np.where(has_next, last, rows)
    with np.errstate(divide="ignore", invalid="ignore"):
        time_diff = 1e-6 * timestamp_us[last].astype(float) - 1e-6 * timestamp_us[first].astype(float)
        velocity = (translation[last] - translation[first]) / time_diff[:, None]
    limit = np.where(has_prev & has_next, 2 * MAX_TIME_DIFF_S, MAX_TIME_DIFF_S)
    velocity[(~has_prev & ~has_next) | (time_diff > limit)] = np.nan
    return velocity


@dataclass
class TableIndex:
    """The index's arrays (memory-mapped, read-only) and its small tables (scenes, names)."""
    arrays: dict[str, np.ndarray]
    scenes: list[dict]  # name, token, description, location, first (keyframe row), count
    categories: list[str]
    visibilities: list[str]
    folder: Path

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            return self.__dict__["arrays"][name]
        except KeyError:
            raise AttributeError(name) from None

    def filename(self, sd: int) -> str:
        start, end = self.sd_file_offsets[sd], self.sd_file_offsets[sd + 1]
        return bytes(self.sd_file_blob[start:end]).decode()


class _DamagedFile(Exception):
    """An index file that is not what the build wrote: which one, and what is wrong with it."""

    def __init__(self, path: Path, why: str):
        super().__init__(f"{path} {why}")
        self.path, self.why = path, why


def _sha256(fh) -> str:
    """SHA-256 (hex) of a whole open file, read HASH_CHUNK_BYTES at a time."""
    digest, buf = hashlib.sha256(), bytearray(HASH_CHUNK_BYTES)
    fh.seek(0)
    while n := fh.readinto(buf):
        digest.update(memoryview(buf)[:n])
    return digest.hexdigest()


def _stat_key(st: os.stat_result, digest: str) -> list:
    """What verified.json records of a file whose bytes matched `digest`: any write changes one of these."""
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, digest]


def _read_bounded(path: Path) -> tuple[bytes, os.stat_result]:
    """A small file of the index and its stat, read from one open file; at most MAX_JSON_BYTES."""
    with open(path, "rb") as fh:
        st, data = os.fstat(fh.fileno()), fh.read(MAX_JSON_BYTES + 1)
    if len(data) > MAX_JSON_BYTES:
        raise ValueError(f"over {MAX_JSON_BYTES} bytes")
    return data, st


def _write_meta(folder: Path, meta: dict) -> None:
    """meta.json: its first line the SHA-256 of the rest, the JSON (small: checked whole at every open)."""
    body = json.dumps(meta).encode()
    write_bytes_whole(folder / "meta.json", hashlib.sha256(body).hexdigest().encode() + b"\n" + body)


def _read_meta(folder: Path) -> dict:
    path = folder / "meta.json"
    try:
        data, _ = _read_bounded(path)
    except FileNotFoundError:
        raise _DamagedFile(path, "is missing") from None
    except (OSError, ValueError) as exc:
        raise _DamagedFile(path, f"cannot be read ({exc})") from None
    digest, _, body = data.partition(b"\n")
    if hashlib.sha256(body).hexdigest().encode() != digest:
        raise _DamagedFile(path, "holds other bytes than when built (its SHA-256 differs)")
    return json.loads(body)


def _verified(folder: Path) -> tuple[dict, int]:
    """verified.json's records and its mtime (ns); nothing when it is missing or unreadable (all get hashed)."""
    try:
        data, st = _read_bounded(folder / VERIFIED)
        records = json.loads(data)
        return (records, st.st_mtime_ns) if isinstance(records, dict) else ({}, 0)
    except (OSError, ValueError):
        return {}, 0


def _record_verified(folder: Path, records: dict) -> None:
    try:
        write_text_whole(folder / VERIFIED, json.dumps(records))
    except OSError:  # a read-only cache: the next open hashes again
        pass


def _open_array(path: Path, spec: dict, record: list | None, recorded_at_ns: int) -> tuple[np.memmap, list, bool]:
    """One array file memory-mapped, once it is the file the build wrote: there, of its size and header,
    and of its bytes (hashed unless its stat is `record`, written at `recorded_at_ns` after a match).
    Returns the map, the record to keep and whether the bytes were hashed."""
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed by the `with` below; a missing file is told apart first
    except FileNotFoundError:
        raise _DamagedFile(path, "is missing") from None
    with fh:
        st = os.fstat(fh.fileno())
        if st.st_size != spec["bytes"]:
            raise _DamagedFile(path, f"is {st.st_size} bytes long, {spec['bytes']} when built "
                                     "(truncated or overwritten)")
        try:
            read_header = _HEADER_READERS[np.lib.format.read_magic(fh)]
            shape, fortran, dtype = read_header(fh)
        except (ValueError, KeyError, SyntaxError):
            raise _DamagedFile(path, "has a damaged header") from None
        if (dtype.str, list(shape), fortran) != (spec["dtype"], spec["shape"], spec["fortran"]):
            raise _DamagedFile(path, f"has the header of a {dtype.str} array of shape {tuple(shape)}, a "
                                     f"{spec['dtype']} array of shape {tuple(spec['shape'])} when built")
        offset, key = fh.tell(), _stat_key(st, spec["sha256"])
        hashed = key != record or st.st_ctime_ns >= recorded_at_ns  # changed since, or within the record's tick
        if hashed and _sha256(fh) != spec["sha256"]:
            raise _DamagedFile(path, "holds other bytes than when built (its SHA-256 differs)")
        return np.memmap(fh, dtype, "r", offset, tuple(shape), "F" if fortran else "C"), key, hashed


def _read(folder: Path) -> TableIndex:
    """The index, every file checked as the module's docstring says; raises _DamagedFile."""
    meta = _read_meta(folder)
    records, recorded_at_ns = _verified(folder)
    arrays, seen, any_hashed = {}, {}, False
    for name, spec in meta["arrays"].items():
        arrays[name], seen[name], hashed = _open_array(folder / f"{name}.npy", spec, records.get(name),
                                                       recorded_at_ns)
        any_hashed |= hashed
    if any_hashed:
        _record_verified(folder, seen)
    return TableIndex(arrays, meta["scenes"], meta["categories"], meta["visibilities"], folder)


def _current(folder: Path, manifest: dict) -> bool:
    try:
        return json.loads(_read_bounded(folder / "manifest.json")[0]) == manifest
    except (OSError, ValueError):
        return False


def _printable(text: object) -> str:
    """Text for one terminal line: control characters (of a path, say) written as escapes."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in str(text))


def _say_rebuilding(damage: _DamagedFile) -> None:
    print(f"the table index file {_printable(damage.path)} {damage.why}; rebuilding the index",
          file=sys.stderr, flush=True)


def load_index(dataroot: str, version: str) -> TableIndex:
    """The index of a dataroot's tables, built (with a progress bar) when missing or out of date, and
    rebuilt when one of its files is not what the build wrote (one line on stderr names it first)."""
    folder = index_dir(dataroot, version)
    manifest = _manifest(dataroot, version)
    damage = None
    if _current(folder, manifest):
        try:
            return _read(folder)
        except _DamagedFile as exc:
            damage = exc
            _say_rebuilding(damage)
    folder.mkdir(parents=True, exist_ok=True)
    with FileLock(str(folder / "build.lock")):
        if _current(folder, manifest):  # another process may have built it while this one waited
            try:
                return _read(folder)
            except _DamagedFile as exc:
                if damage is None:
                    _say_rebuilding(exc)
        (folder / "manifest.json").unlink(missing_ok=True)
        _build(dataroot, version, folder)
        write_text_whole(folder / "manifest.json", json.dumps(manifest))
        try:
            return _read(folder)
        except _DamagedFile as exc:
            raise DatasetError(f"the table index file {exc.path} {exc.why} right after it was built; the disk "
                               f"or the cache folder {folder} may be failing") from None
