"""Training commands: `openemma-train-detector` (YOLO11n, the paper's recipe) and `openemma-train-regressor`.

The detector trains on nuImages (through the devkit's `nuimages` API), on any nuScenes-format
dataroot (ground-truth boxes projected into CAM_FRONT, clipped, the visible ones kept), or on
synthetic frames generated from seeds. Either way the data is first written in YOLO format
(`images/`, `labels/`, `data.yaml`; images are symlinked, not copied) and then handed to
ultralytics. Defaults are the paper's recipe: YOLO11n from COCO weights (`yolo11n.pt`, when it is
present locally; otherwise `yolo11n.yaml` from scratch, with a note), 640x360 input (imgsz 640,
rectangular batches), 300 epochs, batch 50, SGD with lr0 0.01 falling linearly to lr0 * lrf =
0.0001, momentum 0.937, weight decay 0.0005. Every value is a flag; `--extra` passes any other
ultralytics training argument.

The regressor trains a MultiBin model on crops of the same projected ground-truth boxes, with
their sizes and local angles as targets.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from nuscenes.eval.detection.utils import category_to_detection_name

from openemma.data import open_dataset
from openemma.detection.boxes2d import gt_in_image
from openemma.detection.classes import to_nuscenes_category
from openemma.detection.detector2d import resolve_weights, ultralytics_offline
from openemma.detection.dimensions import ClassDimensions
from openemma.detection.orientation import alpha_from_yaw

# YOLO class list: the nuScenes detection classes (names map back through classes.SHORT_TO_NUSCENES)
YOLO_CLASSES = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle",
                "traffic_cone", "barrier")


def yolo_class_of(category: str) -> int | None:
    """YOLO class index of a nuScenes / nuImages category (None: not a detection class)."""
    category = to_nuscenes_category(category) or category
    name = category_to_detection_name(category)
    return YOLO_CLASSES.index(name) if name in YOLO_CLASSES else None


@dataclass
class LabelFilter:
    """Which projected ground-truth boxes become labels or crops."""
    min_visible_fraction: float = 0.2  # share of the projected box inside the image
    max_occluded_fraction: float = 0.7  # share of the 2D box behind nearer boxes' 2D boxes
    min_size_px: float = 4.0
    max_range_m: float | None = 80.0


def _write_yolo_labels(path: Path, classes: list[int], boxes_xyxy: np.ndarray, image_size_wh) -> None:
    w, h = image_size_wh
    lines = []
    for c, (x0, y0, x1, y1) in zip(classes, np.asarray(boxes_xyxy, float).reshape(-1, 4)):
        lines.append(f"{c} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} {(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}")
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def _link_image(src: str, out_dir: Path, split: str, stem: str) -> Path:
    image_dir, label_dir = out_dir / "images" / split, out_dir / "labels" / split
    image_dir.mkdir(parents=True, exist_ok=True)
    label_dir.mkdir(parents=True, exist_ok=True)
    dst = image_dir / (stem + Path(src).suffix)
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(os.path.abspath(src))
    return label_dir / (stem + ".txt")


def export_nuscenes_yolo(dataroot: str, version: str, out_dir: str | Path, split: str,
                         filters: LabelFilter | None = None, scenes: list[str] | None = None,
                         keyframe_step: int = 1) -> int:
    """Write every `keyframe_step`-th CAM_FRONT keyframe of a nuScenes-format dataroot as YOLO images +
    labels (consecutive keyframes are near duplicates); returns the image count."""
    filters = filters or LabelFilter()
    ds = open_dataset(dataroot, version)
    out_dir = Path(out_dir)
    n = 0
    for scene in scenes or [s.name for s in ds.scenes()]:
        for token in ds.sample_tokens(scene)[::keyframe_step]:
            f = ds.frame(token)
            idx, boxes = gt_in_image(f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, filters.max_range_m,
                                     filters.min_visible_fraction, filters.max_occluded_fraction, filters.min_size_px)
            classes = [yolo_class_of(f.gt_boxes[i].category) for i in idx]
            keep = [k for k, c in enumerate(classes) if c is not None]
            label = _link_image(f.image_path, out_dir, split, token)
            _write_yolo_labels(label, [classes[k] for k in keep], boxes[keep], f.image_size_wh)
            n += 1
    return n


def export_nuimages_yolo(dataroot: str, version: str, out_dir: str | Path, split: str,
                         max_images: int | None = None, min_size_px: float = 4.0) -> int:
    """Write the key camera images of a nuImages version (object_ann boxes) as YOLO images + labels."""
    from nuimages import NuImages

    nuim = NuImages(dataroot=dataroot, version=version, lazy=True, verbose=False)
    category_name = {c["token"]: c["name"] for c in nuim.category}
    anns_of = defaultdict(list)
    for ann in nuim.object_ann:
        anns_of[ann["sample_data_token"]].append(ann)
    out_dir = Path(out_dir)
    n = 0
    for sample in nuim.sample[:max_images]:
        sd = nuim.get("sample_data", sample["key_camera_token"])
        classes, boxes = [], []
        for ann in anns_of[sd["token"]]:
            c = yolo_class_of(category_name[ann["category_token"]])
            x0, y0, x1, y1 = ann["bbox"]
            if c is not None and min(x1 - x0, y1 - y0) >= min_size_px:
                classes.append(c)
                boxes.append((x0, y0, x1, y1))
        label = _link_image(os.path.join(dataroot, sd["filename"]), out_dir, split, sd["token"])
        _write_yolo_labels(label, classes, np.array(boxes, float), (sd["width"], sd["height"]))
        n += 1
    return n


def write_data_yaml(out_dir: str | Path) -> Path:
    out_dir = Path(out_dir).resolve()
    path = out_dir / "data.yaml"
    path.write_text(yaml.safe_dump({"path": str(out_dir), "train": "images/train", "val": "images/val",
                                    "names": dict(enumerate(YOLO_CLASSES))}, sort_keys=False))
    return path


def synthetic_dataroots(seeds: list[int], workdir: str | Path) -> list[str]:
    """Generate one synthetic dataroot per seed under workdir (reused when already there)."""
    from openemma.data import synthetic

    roots = []
    for seed in seeds:
        root = Path(workdir) / f"synthetic-seed{seed}"
        if not (root / synthetic.VERSION / "sample.json").is_file():
            synthetic.generate(str(root), seed=seed)
        roots.append(str(root))
    return roots


@dataclass
class DetectorTrainArgs:
    """Convert a dataset to YOLO format and fine-tune YOLO11n (defaults: the paper's recipe)."""
    source: Literal["nuimages", "nuscenes", "synthetic"] = "synthetic"
    dataroot: str = ""  # nuImages or nuScenes dataroot (not for synthetic)
    version: str = "v1.0-train"  # nuImages / nuScenes version to train on
    val_version: str = ""  # version to validate on; empty: hold out val_fraction of the training data
    val_fraction: float = 0.1  # by scene for nuscenes, by image for nuimages
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3, 4])  # synthetic training seeds (not the demo's)
    val_seeds: list[int] = field(default_factory=lambda: [101])  # synthetic validation seeds
    max_images: int | None = None  # nuImages: cap per split
    keyframe_step: int = 1  # nuscenes / synthetic: use every n-th keyframe
    workdir: str = "runs/openemma-detector"  # YOLO dataset, generated data and ultralytics runs go here
    out: str = ""  # copy the best weights here when done
    model: str = "yolo11n.pt"  # COCO weights if present locally, else the same architecture from .yaml
    epochs: int = 300
    batch: int = 50
    imgsz: int = 640  # longest side: 640x360 for 16:9 frames
    rect: bool = True  # rectangular batches (keeps 640x360 instead of 640x640 mosaics)
    optimizer: str = "SGD"
    lr0: float = 0.01
    lrf: float = 0.01  # final lr = lr0 * lrf = 0.0001
    cos_lr: bool = False  # False: linear decay
    momentum: float = 0.937
    weight_decay: float = 0.0005
    device: str = "cpu"
    workers: int = 2
    seed: int = 0
    plots: bool = False
    extra: dict[str, str] = field(default_factory=dict)  # any other ultralytics train argument, KEY VALUE


def prepare_detector_data(args: DetectorTrainArgs) -> Path:
    """Write the YOLO dataset of `args` under workdir/yolo; returns data.yaml."""
    out_dir = Path(args.workdir) / "yolo"
    if out_dir.exists():
        shutil.rmtree(out_dir)
    if args.source == "synthetic":
        for root in synthetic_dataroots(args.seeds, args.workdir):
            export_nuscenes_yolo(root, _synthetic_version(), out_dir, "train", keyframe_step=args.keyframe_step)
        for root in synthetic_dataroots(args.val_seeds, args.workdir):
            export_nuscenes_yolo(root, _synthetic_version(), out_dir, "val", keyframe_step=args.keyframe_step)
    elif args.source == "nuscenes":
        step = args.keyframe_step
        if args.val_version:
            export_nuscenes_yolo(args.dataroot, args.version, out_dir, "train", keyframe_step=step)
            export_nuscenes_yolo(args.dataroot, args.val_version, out_dir, "val", keyframe_step=step)
        else:
            scenes = [s.name for s in open_dataset(args.dataroot, args.version).scenes()]
            n_val = max(1, int(round(args.val_fraction * len(scenes)))) if len(scenes) > 1 else 0
            export_nuscenes_yolo(args.dataroot, args.version, out_dir, "train", scenes=scenes[n_val:] or scenes,
                                 keyframe_step=step)
            export_nuscenes_yolo(args.dataroot, args.version, out_dir, "val", scenes=scenes[:n_val] or scenes,
                                 keyframe_step=step)
    else:
        export_nuimages_yolo(args.dataroot, args.version, out_dir, "train", args.max_images)
        if args.val_version:
            export_nuimages_yolo(args.dataroot, args.val_version, out_dir, "val", args.max_images)
        else:
            _hold_out(out_dir, args.val_fraction)
    return write_data_yaml(out_dir)


def _synthetic_version() -> str:
    from openemma.data import synthetic

    return synthetic.VERSION


def _hold_out(out_dir: Path, fraction: float) -> None:
    """Move every 1/fraction-th training image (and label) to the validation split."""
    images = sorted((out_dir / "images" / "train").iterdir())
    step = max(2, int(round(1 / max(fraction, 1e-6))))
    for split in ("images", "labels"):
        (out_dir / split / "val").mkdir(parents=True, exist_ok=True)
    for image in images[::step]:
        label = out_dir / "labels" / "train" / (image.stem + ".txt")
        image.rename(out_dir / "images" / "val" / image.name)
        label.rename(out_dir / "labels" / "val" / label.name)


def _start_model(name: str) -> str:
    """The starting weights: `name` if it resolves locally, else its .yaml architecture (from scratch)."""
    try:
        return resolve_weights(name)
    except FileNotFoundError:
        if not name.endswith(".pt"):
            raise
        yaml_name = Path(name).with_suffix(".yaml").name
        print(f"note: {name} (COCO-pretrained weights) is not available locally; training {yaml_name} from "
              f"scratch. Put {name} in the working directory or ultralytics' weights dir to fine-tune instead.")
        return yaml_name


def train_detector(args: DetectorTrainArgs) -> dict:
    """Prepare the data, train, validate the result; returns the weights path, mAP50 (overall and per
    class), mAP50-95, the starting model and the wall time."""
    t0 = time.time()
    data_yaml = prepare_detector_data(args)
    ultralytics_offline()
    from ultralytics import YOLO

    start = _start_model(args.model)
    model = YOLO(start, task="detect")
    extra = {k: yaml.safe_load(v) for k, v in args.extra.items()}
    model.train(data=str(data_yaml), epochs=args.epochs, batch=args.batch, imgsz=args.imgsz, rect=args.rect,
                optimizer=args.optimizer, lr0=args.lr0, lrf=args.lrf, cos_lr=args.cos_lr, momentum=args.momentum,
                weight_decay=args.weight_decay, device=args.device, workers=args.workers, seed=args.seed,
                plots=args.plots, project=str(Path(args.workdir).resolve() / "runs"), name="train", exist_ok=True,
                verbose=False, **extra)
    best = Path(model.trainer.best) if Path(model.trainer.best).is_file() else Path(model.trainer.last)
    metrics = YOLO(str(best)).val(data=str(data_yaml), imgsz=args.imgsz, rect=True, batch=max(1, min(args.batch, 16)),
                                   device=args.device, workers=args.workers, plots=False, verbose=False,
                                   project=str(Path(args.workdir).resolve() / "runs"), name="val", exist_ok=True)
    weights = best
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(best, args.out)
        weights = Path(args.out)
    summary = {"weights": str(weights), "start": start, "data": str(data_yaml),
               "mAP50": float(metrics.box.map50), "mAP50_95": float(metrics.box.map),
               "per_class_mAP50": {YOLO_CLASSES[int(c)]: float(metrics.box.ap50[i])
                                   for i, c in enumerate(metrics.box.ap_class_index)},
               "seconds": time.time() - t0}
    return summary


def train_detector_main() -> None:
    import tyro

    summary = train_detector(tyro.cli(DetectorTrainArgs))
    print(json.dumps(summary, indent=1))


# --- regressor --------------------------------------------------------------------------------------


@dataclass
class RegressorTrainArgs:
    """Train the MultiBin regressor on crops of projected ground-truth boxes (sizes and local angles)."""
    source: Literal["nuscenes", "synthetic"] = "synthetic"
    dataroot: str = ""  # nuScenes-format dataroot (not for synthetic)
    version: str = "v1.0-trainval"
    seeds: list[int] = field(default_factory=lambda: [1, 2, 3, 4])
    workdir: str = "runs/openemma-regressor"
    out: str = "runs/openemma-regressor/multibin.pt"
    max_crops: int | None = None
    epochs: int = 10
    batch: int = 32
    lr: float = 1e-4
    momentum: float = 0.9
    w_orientation: float = 0.4
    w_dimension: float = 0.6
    half: bool = True  # store float16 weights (22 MB instead of 45 MB)
    device: str = "cpu"
    seed: int = 0
    min_size_px: float = 16.0
    input_size: int = 224  # crop side; smaller trains faster on a CPU (YOLO3D uses 224)
    keyframe_step: int = 1


def regressor_crops(dataroots: list[tuple[str, str]], filters: LabelFilter, size: int, keyframe_step: int = 1,
                    max_crops: int | None = None):
    """(crops uint8 (N, size, size, 3) RGB, categories, wlh (N, 3), alpha (N,)) from nuScenes-format dataroots."""
    from openemma.detection.multibin import crop_boxes

    crops, categories, wlh, alpha = [], [], [], []
    for root, version in dataroots:
        ds = open_dataset(root, version)
        for scene in ds.scenes():
            for token in ds.sample_tokens(scene.name)[::keyframe_step]:
                f = ds.frame(token)
                idx, boxes = gt_in_image(f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, filters.max_range_m,
                                         filters.min_visible_fraction, filters.max_occluded_fraction,
                                         filters.min_size_px)
                keep = [k for k, i in enumerate(idx) if yolo_class_of(f.gt_boxes[i].category) is not None]
                if not keep:
                    continue
                crops.append(crop_boxes(f.image_rgb, boxes[keep], size))
                for k in keep:
                    g = f.gt_boxes[idx[k]]
                    categories.append(g.category)
                    wlh.append(g.wlh)
                    alpha.append(float(alpha_from_yaw(g.yaw, boxes[k], f.K, f.T_ego_cam[:3, :3].T)))
    if not crops:
        raise ValueError(f"no ground-truth box in {[r for r, _ in dataroots]} passes the crop filters {filters}")
    n = len(categories) if max_crops is None else min(max_crops, len(categories))
    return np.concatenate(crops)[:n], categories[:n], np.array(wlh)[:n], np.array(alpha)[:n]


def train_regressor(args: RegressorTrainArgs) -> dict:
    """Train and save a MultiBin checkpoint in our format; returns {"weights", "final_loss", ...}."""
    import torch

    from openemma.detection.multibin import MultiBin, MultiBinConfig, MultiBinRegressor, encode_alpha, multibin_loss, normalise

    t0 = time.time()
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    if args.source == "synthetic":
        roots = [(r, _synthetic_version()) for r in synthetic_dataroots(args.seeds, args.workdir)]
    else:
        roots = [(args.dataroot, args.version)]
    filters = LabelFilter(min_visible_fraction=0.8, max_occluded_fraction=0.3, min_size_px=args.min_size_px)
    crops, categories, wlh, alpha = regressor_crops(roots, filters, args.input_size, args.keyframe_step,
                                                    args.max_crops)
    dims = ClassDimensions.from_annotations(categories, wlh)
    residual = torch.from_numpy(wlh - np.stack([dims.wlh(c) for c in categories])).float()

    model = MultiBinRegressor(MultiBinConfig(input_size=args.input_size)).to(args.device).train()
    opt = torch.optim.SGD(model.parameters(), lr=args.lr, momentum=args.momentum)
    losses = []
    print(f"{len(crops)} crops of {sorted(set(categories))}", flush=True)
    for epoch in range(args.epochs):
        order = rng.permutation(len(crops))
        for start in range(0, len(order), args.batch):
            b = order[start:start + args.batch]
            batch, a = crops[b].copy(), alpha[b].copy()
            flip = rng.random(len(b)) < 0.5  # a mirrored crop shows the mirrored angle: alpha -> pi - alpha
            batch[flip] = batch[flip][:, :, ::-1]
            a[flip] = np.pi - a[flip]
            member, sincos = encode_alpha(a, model.config.n_bins)
            loss = multibin_loss(*model(normalise(batch).to(args.device)), torch.from_numpy(member).to(args.device),
                                 torch.from_numpy(sincos).to(args.device), residual[b].to(args.device),
                                 args.w_orientation, args.w_dimension)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        n_batches = -(-len(crops) // args.batch)
        print(f"epoch {epoch + 1}/{args.epochs}: mean loss {np.mean(losses[-n_batches:]):.4f}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    MultiBin(model, dims).save(args.out, half=args.half)
    return {"weights": args.out, "n_crops": len(crops), "epochs": args.epochs, "first_loss": losses[0],
            "final_loss": float(np.mean(losses[-max(1, len(losses) // 10):])), "seconds": time.time() - t0}


def train_regressor_main() -> None:
    import tyro

    summary = train_regressor(tyro.cli(RegressorTrainArgs))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":  # python -m openemma.detection.train {detector,regressor} [flags]
    import sys

    command = sys.argv.pop(1) if len(sys.argv) > 1 else ""
    if command not in ("detector", "regressor"):
        raise SystemExit("usage: python -m openemma.detection.train {detector,regressor} [--help | flags]")
    train_detector_main() if command == "detector" else train_regressor_main()
