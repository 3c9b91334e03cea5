"""`openemma-eval report`: results files as a folder of static files.

    DIR/index.html          the page: summary tables, the frame list (worst first, filters), the frame view
    DIR/data/frames.js      every frame's scores and paths (ego frame, metres), loaded by a <script> tag
    DIR/data/text/N.js      one scene's answers per model, loaded when one of its frames is opened
    DIR/images/TOKEN.jpg    the camera image with every run's corridor, where the dataset is at hand

The data files are JavaScript, not JSON, because a page opened from file:// may not fetch(); every string in
them comes from results files and is written as an escaped JSON string, and the page only ever puts text into
the document as text. Frames come in the order the worst run did on them: failed or unparsed by the most runs
first, then by the largest L2 avg.
"""
from __future__ import annotations

import html
import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from openemma.data import Dataset, DatasetError
from openemma.data.maps import MapLayer
from openemma.evaluation.baseline import baseline_records
from openemma.evaluation.compare import Run, frame_names, load_runs
from openemma.evaluation.summary import summary_markdown, summary_rows
from openemma.metrics import ALL_CONVENTIONS
from openemma.render.drawing import COMPARE_PALETTE, PRED_RGB, draw_front_overlays, scale_intrinsics
from openemma.report.page import PAGE
from openemma.report.summary_html import markdown_html

IMAGE_WIDTH_PX = 800
JPEG_QUALITY = 80
COLOURS = (PRED_RGB, *COMPARE_PALETTE)


@dataclass(frozen=True)
class ReportStats:
    """What a build wrote, for the command's last line and the benchmark."""
    out: Path
    n_frames: int
    n_runs: int
    n_images: int
    n_bytes: int
    seconds: float


def _rounded_path(xy, digits: int = 2) -> list:
    return [[round(float(x), digits), round(float(y), digits)] for x, y in np.asarray(xy, dtype=float).reshape(-1, 2)]


def _number(value, digits: int = 3):
    """A finite number rounded, else None (JSON has no NaN)."""
    return round(float(value), digits) if isinstance(value, (int, float)) and math.isfinite(value) else None


def script_data(call: str, value) -> str:
    """`call(value);` as JavaScript that is safe inside a <script> element and as a file: JSON with every
    non-ASCII character and every <, > and & escaped, so no string in it can end the script."""
    text = json.dumps(value, ensure_ascii=True, separators=(",", ":"), allow_nan=False)
    for char, escaped in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026")):
        text = text.replace(char, escaped)
    return f"{call}({text});\n"


def _frame_entry(token: str, runs: list[Run], names: dict[str, str]) -> tuple[dict, tuple]:
    first = next(run.records[token] for run in runs if token in run.records)
    entry = {"t": token, "s": first.scene_name, "n": names.get(token, token), "past": _rounded_path(first.past_xy),
             "gt": _rounded_path(first.gt_future_xy), "img": None, "r": {}}
    bad, worst = 0, -1.0
    for i, run in enumerate(runs):
        record = run.records.get(token)
        if record is None:
            continue
        s = run.scores[token]
        l2 = [_number(s.get(k)) for k in ("1s", "2s", "3s", "avg")]
        parsed = l2[2] is not None
        failed = bool(s.get("failed"))
        bad += failed or not parsed
        worst = max(worst, l2[3] if l2[3] is not None else -1.0)
        entry["r"][str(i)] = {"st": record.status, "l2": l2, "f": failed, "p": _number(record.pdm.get("pdms")),
                              "xy": _rounded_path(record.trajectory_xy), "i": record.intent or ""}
    return entry, (-bad, -worst)


def _draw_image(ds: Dataset, token: str, runs: list[Run], out: Path) -> bool:
    """The camera image with the ground truth and every run's corridor; False when the frame is not in `ds`."""
    try:
        frame = ds.frame(token)
        image = frame.image_rgb
    except (DatasetError, OSError, ValueError, KeyError):
        return False
    scale = IMAGE_WIDTH_PX / image.shape[1]
    image = cv2.resize(image, (IMAGE_WIDTH_PX, round(image.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    K = scale_intrinsics(frame.K, scale)
    drawn = [(i, run.records[token]) for i, run in enumerate(runs) if token in run.records]
    paths = [(np.asarray(r.trajectory_xy, dtype=float), COLOURS[i % len(COLOURS)], chr(ord("A") + i))
             for i, r in drawn if r.trajectory_xy]
    first = drawn[0][1]
    draw_front_overlays(image, K, frame.T_cam_ego, gt_future_xy=np.asarray(first.gt_future_xy, dtype=float),
                        compared=paths)
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if ok:
        out.write_bytes(jpeg.tobytes())
    return bool(ok)


def _folder_size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def build_report(results: list[Path], out: Path, ds: Dataset | None = None, select: str | None = None,
                 title: str = "OpenEMMA results") -> ReportStats:
    """Write the report of every experiment in `results` to `out` (emptied first when it is an old report)."""
    t0 = time.perf_counter()
    runs = load_runs(results, select)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not (out / "index.html").is_file() or not (out / "data").is_dir():
            raise ValueError(f"{out} is not empty and not a report: pick a new folder")
        shutil.rmtree(out)
    (out / "data" / "text").mkdir(parents=True)
    all_records = [r for run in runs for r in run.records.values()]
    names = frame_names(all_records)
    tokens = list(dict.fromkeys(r.sample_token for r in all_records))
    entries = sorted((_frame_entry(t, runs, names) for t in tokens), key=lambda e: e[1])
    frames = [e for e, _ in entries]
    scenes = list(dict.fromkeys(f["s"] for f in frames))
    scene_file = {s: i for i, s in enumerate(sorted(scenes))}
    n_images = 0
    if ds is not None:
        (out / "images").mkdir()
        for i, f in enumerate(frames):
            image = out / "images" / f"{i}.jpg"  # not the token: a results file's token is untrusted text
            if _draw_image(ds, f["t"], runs, image):
                f["img"] = f"images/{image.name}"
                n_images += 1
    for scene, index in scene_file.items():
        texts = {}
        for f in frames:
            if f["s"] != scene:
                continue
            texts[f["t"]] = {str(i): [[name, stage.output] for name, stage in run.records[f["t"]].stages.items()]
                             for i, run in enumerate(runs) if f["t"] in run.records}
        (out / "data" / "text" / f"{index}.js").write_text(script_data("reportText", [scene, texts]))
    for f in frames:
        f["x"] = scene_file[f["s"]]
    baseline = baseline_records(all_records, ds, MapLayer(ds) if ds is not None else None)
    rows = summary_rows(all_records, baseline=baseline)
    summary = markdown_html(summary_markdown(rows, conventions=ALL_CONVENTIONS))
    models = [{"name": run.name, "rgb": "#%02x%02x%02x" % COLOURS[i % len(COLOURS)], "letter": chr(ord("A") + i)}
              for i, run in enumerate(runs)]
    (out / "data" / "frames.js").write_text(script_data("reportData", {"models": models, "frames": frames,
                                                                       "scenes": sorted(scenes)}))
    (out / "index.html").write_text(PAGE.replace("{{TITLE}}", html.escape(title)).replace("{{SUMMARY}}", summary))
    return ReportStats(out, len(frames), len(runs), n_images, _folder_size(out), time.perf_counter() - t0)
