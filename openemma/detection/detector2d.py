"""2D object detection with ultralytics YOLO, offline, with classes as nuScenes categories.

The paper runs a YOLO11n fine-tuned on nuImages at a 640x360 input. `imgsz=640` is that: ultralytics
scales the longer side to 640 and pads the shorter to a multiple of the stride (a 1600x900 frame
becomes 640x360 content in a 640x384 tensor). Weights come from a path or a name already in
ultralytics' weights directory; nothing is downloaded (a missing file is an error that says what
to pass). A `.yaml` architecture (e.g. "yolo11n.yaml") builds a randomly initialised model.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from openemma.detection.classes import to_nuscenes_category
from openemma.paths import cache_root

# package data (openemma/assets/detector), a real file next to the code: ultralytics and torch need a path
DEMO_WEIGHTS = Path(__file__).resolve().parents[1] / "assets" / "detector" / "yolo11n_synthetic.pt"
DEMO_CONF = 0.1  # chosen on the validation seed: >= 90% recall of unoccluded cars (openemma/assets/detector/README.md)


@dataclass
class Detection2D:
    box_xyxy: np.ndarray  # (4,) xmin, ymin, xmax, ymax in pixels of the input image
    score: float
    category: str  # nuScenes category name
    label: str  # the detector's own class name


def ultralytics_offline():
    """Import ultralytics set up never to reach the network: the settings ENVIRONMENT.md lists.

    The environment variables only take effect if ultralytics is not imported yet; the font that
    plotting and training otherwise fetch is copied from matplotlib either way.
    """
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_AUTOINSTALL", "0")
    os.environ.setdefault("YOLO_VERBOSE", "0")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(cache_root() / "ultralytics"))
    import matplotlib
    import ultralytics
    from ultralytics.utils import SETTINGS, USER_CONFIG_DIR

    if SETTINGS.get("sync", True):
        SETTINGS.update({"sync": False})
    font = Path(USER_CONFIG_DIR) / "Arial.ttf"
    if not font.exists():
        font.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf", font)
    return ultralytics


def resolve_weights(weights: str | os.PathLike) -> str:
    """A local weights file for `weights` (a path, or a name in ultralytics' weights dir); never downloads."""
    path = Path(weights).expanduser()
    if path.suffix in (".yaml", ".yml") or path.is_file():
        return str(path)
    ultralytics_offline()
    from ultralytics.utils import SETTINGS

    cached = Path(SETTINGS["weights_dir"]) / path.name
    if path.name == str(weights) and cached.is_file():
        return str(cached)
    raise FileNotFoundError(
        f"no YOLO weights at {str(weights)!r} (nor in ultralytics' weights dir {SETTINGS['weights_dir']}); "
        f"nothing is downloaded. Pass weights= a local .pt file: OpenEMMA's yolo11n fine-tuned on nuImages "
        f"(downloaded yourself), the synthetic demo weights {DEMO_WEIGHTS}, a model you trained with "
        f"openemma-train-detector, or a .yaml architecture such as 'yolo11n.yaml' for random weights")


class Detector2D:
    """A YOLO model whose detections come out as Detection2D with nuScenes categories.

    `class_map` overrides the mapping of the model's class names (name -> nuScenes category, or
    None to drop a class); other names go through `to_nuscenes_category`. Classes with no nuScenes
    category are dropped.
    """

    def __init__(self, weights: str | os.PathLike, conf: float = 0.25, iou: float = 0.7, imgsz=640,
                 device: str = "cpu", max_det: int = 300, class_map: dict[str, str | None] | None = None):
        self.weights = resolve_weights(weights)
        ultralytics_offline()
        from ultralytics import YOLO

        self.model = YOLO(self.weights, task="detect")
        self.conf, self.iou, self.imgsz, self.device, self.max_det = conf, iou, imgsz, device, max_det
        self.names: dict[int, str] = {int(k): str(v) for k, v in self.model.names.items()}
        overrides = class_map or {}
        self.category_of: dict[int, str | None] = {
            i: overrides[n] if n in overrides else to_nuscenes_category(n) for i, n in self.names.items()}

    @classmethod
    def demo(cls, **kwargs) -> "Detector2D":
        """The bundled demo detector (trained on synthetic frames only) at its validated threshold."""
        return cls(DEMO_WEIGHTS, **{"conf": DEMO_CONF, **kwargs})

    def describe(self) -> str:
        """What the boxes come from, for labels in an app."""
        if Path(self.weights).resolve() == DEMO_WEIGHTS.resolve():
            return "YOLO11n demo weights, trained on synthetic frames only (openemma/assets/detector)"
        return f"YOLO {Path(self.weights).name}"

    def detect(self, image_rgb: np.ndarray) -> list[Detection2D]:
        """Detections in one HxWx3 uint8 RGB image, highest score first."""
        result = self.model.predict(np.ascontiguousarray(image_rgb[..., ::-1]), imgsz=self.imgsz, conf=self.conf,
                                    iou=self.iou, device=self.device, max_det=self.max_det, verbose=False)[0]
        boxes = result.boxes
        xyxy = boxes.xyxy.cpu().numpy().astype(float)
        scores = boxes.conf.cpu().numpy().astype(float)
        classes = boxes.cls.cpu().numpy().astype(int)
        out = [Detection2D(box_xyxy=b, score=float(s), category=self.category_of[c], label=self.names[c])
               for b, s, c in zip(xyxy, scores, classes) if self.category_of.get(c) is not None]
        return sorted(out, key=lambda d: -d.score)

    __call__ = detect
