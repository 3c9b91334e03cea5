"""Published LightEMMA runs as our run records, so that real models' answers are scored and browsed here.

LightEMMA (arXiv 2505.00284) writes one JSON file per scene (`<model>/output/scene-*.json`) with,
per keyframe, the three prompts and answers of its chain of thought (scene, intent, then six
[speed, curvature] pairs), tokens and seconds per call, the six past pairs shown to the model and
the six true future positions (ego frame, 0.5 .. 3 s). Every frame becomes one RunRecord, whatever
its answer: nothing is dropped, an unreadable answer is a record with its parse status.

The files may come from anyone: a scene file is read only when it is a regular file inside the
folder given, of at most MAX_SCENE_FILE_BYTES; a scene file or a frame that is not LightEMMA's is
reported in one line naming the file and the frame, and the other frames are imported.
"""
from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from openemma.evaluation.records import RunRecord, dumps, json_safe, scores_by_convention
from openemma.evaluation.results_file import (MAX_DEPTH, MAX_LINE_BYTES, RESULTS, FileRefused, ResultsFile,
                                              nested_deeper_than, read_bounded)
from openemma.kinematics import integrate
from openemma.metrics import CONVENTIONS, l2_errors
from openemma.parsing import parse_speed_curvature

METHOD = "lightemma"
N_FUTURE = 6  # LightEMMA predicts 3 s
DT_S = 0.5
# LightEMMA's three calls and what they answer, as our stage names
STAGES = (("scene_description", "scene_prompt", "scene_description"),
          ("driving_intent", "intent_prompt", "driving_intent"),
          ("trajectory", "waypoint_prompt", "pred_actions_str"))
MAX_SCENE_FILE_BYTES = 32_000_000  # the published ones are at most 0.3 MB (about 40 frames)
SHOWN_CHARS = 40  # of a value quoted in a message

Report = Callable[[str], None]  # one line about a scene file or a frame that was skipped


class NotALightEMMARun(ValueError):
    """A folder without LightEMMA's output/scene-*.json files (or none of whose frames could be read)."""


class FrameError(ValueError):
    """A frame (or a scene file) that is not as LightEMMA writes it; the message says what is wrong."""


def printable(value, limit: int | None = None) -> str:
    """Text safe on a terminal: control characters (escape sequences) written as escapes, cut at `limit`."""
    text = str(value)
    if limit is not None and len(text) > limit:
        text = text[:limit] + "…"
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr)


def run_folders(path) -> list[Path]:
    """The model folders under `path`: itself when it holds output/scene-*.json, else its children that do."""
    path = Path(path).expanduser()
    if not path.is_dir():
        raise NotALightEMMARun(f"{printable(path)} is not a folder")
    folders = [path] if any((path / "output").glob("scene-*.json")) else \
        sorted(p for p in path.iterdir() if p.is_dir() and any((p / "output").glob("scene-*.json")))
    if not folders:
        raise NotALightEMMARun(f"{printable(path)} is not a LightEMMA run: expected output/scene-*.json in it "
                               "or in its subfolders (one per model)")
    return folders


def _text(value) -> str:
    """LightEMMA stores prompts and the first two answers as lists of lines, the last answer as one string."""
    if isinstance(value, list):
        return " ".join(str(v) for v in value)
    return "" if value is None else str(value)


def _object(parent: dict, key: str, where: str = "") -> dict:
    """parent[key] as an object ({} when absent); FrameError when it is something else."""
    value = parent.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise FrameError(f"{where}{key} is {_kind(value)}, not an object")
    return value


def _kind(value) -> str:
    """What a JSON value is, in words (for a message)."""
    if isinstance(value, str):
        return f"the text {printable(repr(value), SHOWN_CHARS)}"
    return {dict: "an object", list: "a list", bool: "true or false", type(None): "null"}.get(
        type(value), f"the number {printable(value, SHOWN_CHARS)}")


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FrameError(f"{what} is {_kind(value)}, not a number")
    return float(value)


def _pairs(value, what: str) -> list[tuple[float, float]]:
    """A list of [a, b] number pairs ([] when absent)."""
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, list) and len(v) == 2 for v in value):
        raise FrameError(f"{what} is not a list of number pairs")
    return [(_number(a, what), _number(b, what)) for a, b in value]


def _count(value) -> int | None:
    """A token count as written, None when it is none."""
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def frame_record(frame: dict, scene_name: str, model: str, prompt_hash: str) -> RunRecord:
    """One LightEMMA frame as a RunRecord (parsed with our parser, trajectory with our integration);
    FrameError when the frame is not as LightEMMA writes it."""
    if not isinstance(frame, dict):
        raise FrameError(f"it is {_kind(frame)}, not an object")
    if not isinstance(frame.get("sample_token"), str) or not frame["sample_token"]:
        raise FrameError("it has no sample_token (text)")
    if nested_deeper_than(frame, MAX_DEPTH):  # its fields keep their depth in the record's line
        raise FrameError(f"it nests lists and objects deeper than {MAX_DEPTH} levels")
    ego, inference = _object(frame, "ego_info"), _object(frame, "inference")
    tokens, times = _object(frame, "token_usage"), _object(frame, "time_usage")
    history = _pairs(ego.get("obs_actions"), "ego_info.obs_actions")
    stages = {}
    for name, prompt_key, answer_key in STAGES:
        used = _object(tokens, prompt_key, "token_usage.")
        seconds = times.get(prompt_key)
        stages[name] = {"prompt": _text(inference.get(prompt_key)), "output": _text(inference.get(answer_key)),
                        "seconds": 0.0 if seconds is None else _number(seconds, f"time_usage.{prompt_key}"),
                        "prompt_tokens": _count(used.get("input")), "completion_tokens": _count(used.get("output"))}
    parsed = parse_speed_curvature(stages["trajectory"]["output"], history=history, n_future=N_FUTURE)
    stages["trajectory"].update(status=parsed.status, message=parsed.message)
    pairs = np.asarray(parsed.pairs, float).reshape(-1, 2)
    trajectory = integrate(pairs[:, 0], pairs[:, 1], dt_s=DT_S) if len(pairs) else np.zeros((0, 2))
    gt = np.asarray(_pairs(ego.get("gt_positions"), "ego_info.gt_positions"), float).reshape(-1, 2)
    past_xy = _pairs(ego.get("obs_positions"), "ego_info.obs_positions")
    l2 = {c: l2_errors(trajectory, gt, c) for c in CONVENTIONS}
    return RunRecord.from_json(json_safe({
        "sample_token": frame["sample_token"], "scene_name": scene_name, "backbone": model, "method": METHOD,
        "prompt_hash": prompt_hash, "settings": {}, "status": parsed.status, "message": parsed.message,
        "pairs": parsed.pairs, "trajectory_xy": trajectory, "gt_future_xy": gt,
        "past_xy": past_xy, "past_speed_mps": [v for v, _ in history],
        "past_curvature_per_m": [k for _, k in history], "l2": l2["stp3"], "l2_uniad": l2["uniad"],
        "l2_by_convention": scores_by_convention(parsed.pairs, gt), "implausible": list(parsed.implausible),
        "n_future": N_FUTURE, "convention": "lightemma",
        "intent": stages["driving_intent"]["output"] or None, "stages": stages,
        "seconds": sum(_number(t, f"time_usage.{k}") for k, t in times.items() if t is not None),
        "frame_index": frame.get("frame_index"), "image_name": frame.get("image_name"),
        "timestamp_us": frame.get("timestamp"),
    }))


def _prompt_hash(frames: list) -> str:
    """The run's prompt set: its first call's text is the same for every frame, so it names the set."""
    first = next((f for f in frames if isinstance(f, dict) and isinstance(f.get("inference"), dict)), {})
    text = _text((first.get("inference") or {}).get("scene_prompt"))
    return hashlib.sha256(f"{METHOD}|{text}".encode()).hexdigest()[:12]


def read_scene(scene_file: Path, inside: Path) -> tuple[list, str, str | None]:
    """A scene file's frames, scene name and model (None when it names none); FrameError saying why the
    file is not LightEMMA's (it is read only if it is a regular file inside `inside`, see read_bounded)."""
    try:
        scene = json.loads(read_bounded(scene_file, MAX_SCENE_FILE_BYTES, inside))
    except RecursionError:
        raise FrameError("its JSON nests too deep to read") from None
    except UnicodeDecodeError:
        raise FrameError("it is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise FrameError(f"it is not JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from None
    except FileRefused as exc:
        raise FrameError(printable(exc.reason)) from None
    except OSError as exc:
        raise FrameError(f"it could not be read ({printable(exc.strerror or exc)})") from None
    if not isinstance(scene, dict) or not isinstance(scene.get("frames"), list):
        raise FrameError("it has no list of frames (an object with 'frames': [...])")
    info, metadata = _object(scene, "scene_info"), _object(scene, "metadata")
    name, model = info.get("name"), metadata.get("model")
    return (scene["frames"], name if isinstance(name, str) and name else scene_file.stem,
            model if isinstance(model, str) and model else None)


def import_run(folder: Path, results: ResultsFile, report: Report = _to_stderr,
               inside: Path | None = None) -> tuple[str, int, int]:
    """Write every frame of one model's run not yet in `results`; returns (model, frames imported, frames
    written). A scene file or a frame that cannot be imported is skipped and `report`ed in one line; scene
    files are read only inside `inside` (default: `folder`)."""
    n_frames = n_written = 0
    model = folder.name
    for scene_file in sorted((folder / "output").glob("scene-*.json")):
        try:
            frames, scene_name, named = read_scene(scene_file, inside or folder)
        except FrameError as exc:
            report(f"{printable(scene_file)} is not a LightEMMA scene file: {exc}; skipped")
            continue
        model = named or model
        prompt_hash = _prompt_hash(frames)
        for index, frame in enumerate(frames):
            try:
                record = frame_record(frame, scene_name, model, prompt_hash)
                line = dumps(record)
                line_bytes = len(line.encode("utf-8"))
                if line_bytes > MAX_LINE_BYTES:
                    raise FrameError(f"its record would be {line_bytes:,} bytes, over the {MAX_LINE_BYTES:,} "
                                     "a results line may hold")
            except (ValueError, TypeError, KeyError, AttributeError) as exc:  # ValueError: FrameError, RecordError
                token = frame.get("sample_token") if isinstance(frame, dict) else None
                which = f"frame {index}" + (f" ({printable(token, SHOWN_CHARS)})" if isinstance(token, str) else "")
                report(f"{printable(scene_file)}, {which}: {printable(exc, 300)}; skipped")
                continue
            n_frames += 1
            if not results.done(record.key):
                results.write(record, line, sync=False)  # synced once when the import closes the file
                n_written += 1
    return model, n_frames, n_written


def import_lightemma(path, out: Path, report: Report = _to_stderr) -> list[tuple[str, int, int]]:
    """Import one model folder, or a folder of model folders, into `out`/results.jsonl (again: no duplicates).
    Scene files and frames that cannot be imported are `report`ed one line each (on stderr by default) and
    the others imported; NotALightEMMARun when not one frame could be."""
    folders = run_folders(path)
    problems: list[str] = []

    def noted(line: str) -> None:
        problems.append(line)
        report(line)

    results = ResultsFile(Path(out) / RESULTS)
    try:
        imported = [import_run(folder, results, noted, Path(path).expanduser()) for folder in folders]
    finally:
        results.close()
    if problems and not any(n_frames for _, n_frames, _ in imported):
        more = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise NotALightEMMARun(f"nothing was imported: {problems[0]}{more}")
    return imported
