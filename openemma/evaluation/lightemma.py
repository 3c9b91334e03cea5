"""Published LightEMMA runs as our run records, so that real models' answers are scored and browsed here.

LightEMMA (arXiv 2505.00284) writes one JSON file per scene (`<model>/output/scene-*.json`) with,
per keyframe, the three prompts and answers of its chain of thought (scene, intent, then six
[speed, curvature] pairs), tokens and seconds per call, the six past pairs shown to the model and
the six true future positions (ego frame, 0.5 .. 3 s). Every frame becomes one RunRecord, whatever
its answer: nothing is dropped, an unreadable answer is a record with its parse status.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from openemma.evaluation.records import RunRecord, json_safe, scores_by_convention
from openemma.evaluation.results_file import RESULTS, ResultsFile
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


class NotALightEMMARun(ValueError):
    """A folder without LightEMMA's output/scene-*.json files."""


def run_folders(path) -> list[Path]:
    """The model folders under `path`: itself when it holds output/scene-*.json, else its children that do."""
    path = Path(path).expanduser()
    if not path.is_dir():
        raise NotALightEMMARun(f"{path} is not a folder")
    folders = [path] if any((path / "output").glob("scene-*.json")) else \
        sorted(p for p in path.iterdir() if p.is_dir() and any((p / "output").glob("scene-*.json")))
    if not folders:
        raise NotALightEMMARun(f"{path} is not a LightEMMA run: expected output/scene-*.json in it or in its "
                               "subfolders (one per model)")
    return folders


def _text(value) -> str:
    """LightEMMA stores prompts and the first two answers as lists of lines, the last answer as one string."""
    if isinstance(value, list):
        return " ".join(str(v) for v in value)
    return "" if value is None else str(value)


def frame_record(frame: dict, scene_name: str, model: str, prompt_hash: str) -> RunRecord:
    """One LightEMMA frame as a RunRecord (parsed with our parser, trajectory with our integration)."""
    ego, inference = frame.get("ego_info") or {}, frame.get("inference") or {}
    tokens, times = frame.get("token_usage") or {}, frame.get("time_usage") or {}
    history = [(float(v), float(k)) for v, k in ego.get("obs_actions") or []]
    stages = {}
    for name, prompt_key, answer_key in STAGES:
        used = tokens.get(prompt_key) or {}
        stages[name] = {"prompt": _text(inference.get(prompt_key)), "output": _text(inference.get(answer_key)),
                        "seconds": float(times.get(prompt_key) or 0.0), "prompt_tokens": used.get("input"),
                        "completion_tokens": used.get("output")}
    parsed = parse_speed_curvature(stages["trajectory"]["output"], history=history, n_future=N_FUTURE)
    stages["trajectory"].update(status=parsed.status, message=parsed.message)
    pairs = np.asarray(parsed.pairs, float).reshape(-1, 2)
    trajectory = integrate(pairs[:, 0], pairs[:, 1], dt_s=DT_S) if len(pairs) else np.zeros((0, 2))
    gt = np.asarray(ego.get("gt_positions") or [], float).reshape(-1, 2)
    l2 = {c: l2_errors(trajectory, gt, c) for c in CONVENTIONS}
    return RunRecord.from_json(json_safe({
        "sample_token": frame["sample_token"], "scene_name": scene_name, "backbone": model, "method": METHOD,
        "prompt_hash": prompt_hash, "settings": {}, "status": parsed.status, "message": parsed.message,
        "pairs": parsed.pairs, "trajectory_xy": trajectory, "gt_future_xy": gt,
        "past_xy": ego.get("obs_positions") or [], "past_speed_mps": [v for v, _ in history],
        "past_curvature_per_m": [k for _, k in history], "l2": l2["stp3"], "l2_uniad": l2["uniad"],
        "l2_by_convention": scores_by_convention(parsed.pairs, gt), "implausible": list(parsed.implausible),
        "n_future": N_FUTURE, "convention": "lightemma",
        "intent": stages["driving_intent"]["output"] or None, "stages": stages,
        "seconds": float(sum(float(t or 0.0) for t in times.values())),
        "frame_index": frame.get("frame_index"), "image_name": frame.get("image_name"),
        "timestamp_us": frame.get("timestamp"),
    }))


def _prompt_hash(first_frame: dict) -> str:
    """The run's prompt set: its first call's text is the same for every frame, so it names the set."""
    text = _text((first_frame.get("inference") or {}).get("scene_prompt"))
    return hashlib.sha256(f"{METHOD}|{text}".encode()).hexdigest()[:12]


def import_run(folder: Path, results: ResultsFile) -> tuple[str, int, int]:
    """Write every frame of one model's run not yet in `results`; returns (model, frames, frames written)."""
    n_frames = n_written = 0
    model = folder.name
    for scene_file in sorted((folder / "output").glob("scene-*.json")):
        try:
            scene = json.loads(scene_file.read_text(encoding="utf-8"))
            frames, info = scene["frames"], scene.get("scene_info") or {}
            model = (scene.get("metadata") or {}).get("model") or model
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise NotALightEMMARun(f"{scene_file} is not a LightEMMA scene file ({type(exc).__name__}: {exc})") \
                from None
        if not frames:
            continue
        scene_name = info.get("name") or scene_file.stem
        prompt_hash = _prompt_hash(frames[0])
        for frame in frames:
            n_frames += 1
            record = frame_record(frame, scene_name, model, prompt_hash)
            if not results.done(record.key):
                results.write(record)
                n_written += 1
    return model, n_frames, n_written


def import_lightemma(path, out: Path) -> list[tuple[str, int, int]]:
    """Import one model folder, or a folder of model folders, into `out`/results.jsonl (again: no duplicates)."""
    folders = run_folders(path)
    results = ResultsFile(Path(out) / RESULTS)
    try:
        return [import_run(folder, results) for folder in folders]
    finally:
        results.close()
