"""MultiBin regressor (Mousavian et al. 2017): box size residuals and local orientation from a crop.

A ResNet-18 trunk (torchvision, built with weights=None: nothing is downloaded) feeds three heads:
dimension residuals (added to the class-average size), per-bin confidences, and per-bin (cos, sin)
of the angle offset from the bin centre. Two bins split the circle of alpha + pi at its centres
pi/2 and 3pi/2, with a small overlap, as YOLO3D does, so its checkpoints decode the same way.

Checkpoints load in two formats:
- ours (`save_checkpoint`): {"format": "openemma-multibin", config, class sizes, state_dict}, RGB
  input, residuals in nuScenes wlh order, optionally stored as float16;
- YOLO3D's (ruhyadi/YOLO3D and OpenEMMA's copy, `resnet18.pkl`): {"model_state_dict": ...} of its
  `ResNet18` module (trunk = the torchvision children up to layer4, flattened 512x7x7, or avg-pooled
  in older revisions) or `ResNet` module (whole torchvision ResNet with fc 512->512). The head
  widths are read from the tensors. Those models see BGR crops (they were trained on cv2 images)
  and predict residuals in KITTI (h, w, l) order, relative to the training set's class averages;
  we add them to our class averages (see `MultiBin.predict`).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import resnet18

from openemma.detection.detector2d import DEMO_WEIGHTS
from openemma.detection.dimensions import ClassDimensions
from openemma.detection.orientation import wrap_angle

INPUT_SIZE = 224
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
FORMAT = "openemma-multibin"
DEMO_REGRESSOR = DEMO_WEIGHTS.parent / "multibin_synthetic.pt"  # trained on synthetic crops (openemma/assets/detector)


def bin_centers(n_bins: int = 2) -> np.ndarray:
    """Centres of the bins on the circle of alpha + pi, in [0, 2 pi)."""
    return (np.arange(n_bins) + 0.5) * (2 * np.pi / n_bins)


def encode_alpha(alpha, n_bins: int = 2, overlap_rad: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Training targets of angles alpha (N,): bin membership (N, n_bins) and (cos, sin) offsets (N, n_bins, 2).

    A bin covers its half-width plus `overlap_rad` either side, so angles near a bin border train both bins.
    """
    angle = (np.asarray(alpha, dtype=float).reshape(-1) + np.pi) % (2 * np.pi)
    offset = angle[:, None] - bin_centers(n_bins)[None, :]
    offset = (offset + np.pi) % (2 * np.pi) - np.pi
    member = (np.abs(offset) <= np.pi / n_bins + overlap_rad).astype(np.float32)
    sincos = np.stack([np.cos(offset), np.sin(offset)], axis=-1).astype(np.float32)
    return member, sincos


def decode_alpha(confidence, orientation) -> np.ndarray:
    """alpha (N,) from bin scores (N, n_bins) and unit (cos, sin) offsets (N, n_bins, 2): the best bin's angle."""
    confidence, orientation = np.asarray(confidence), np.asarray(orientation)
    best = confidence.argmax(axis=1)
    cs = orientation[np.arange(len(best)), best]
    angle = np.arctan2(cs[:, 1], cs[:, 0]) + bin_centers(confidence.shape[1])[best]
    return wrap_angle(angle - np.pi)


def _mlp(widths: list[int]) -> nn.Sequential:
    """Linear layers with ReLU + Dropout between them (Linear modules at indices 0, 3, 6, ...)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2:
            layers += [nn.ReLU(True), nn.Dropout()]
    return nn.Sequential(*layers)


@dataclass
class MultiBinConfig:
    n_bins: int = 2
    trunk: str = "children"  # "children": torchvision children[:-2]; "resnet": whole ResNet, fc 512 -> 512
    pooling: str = "avg"  # for trunk "children": "avg" (512 features) or "flatten" (512 x 7 x 7, YOLO3D)
    orientation_widths: list[int] = field(default_factory=lambda: [512, 256, 256, 4])
    confidence_widths: list[int] = field(default_factory=lambda: [512, 256, 256, 2])
    dimension_widths: list[int] = field(default_factory=lambda: [512, 256, 256, 3])
    channel_order: str = "rgb"  # what the crops were in training: "rgb" ours, "bgr" YOLO3D
    dim_order: str = "wlh"  # order of the dimension residuals: "wlh" ours, "hwl" YOLO3D (KITTI)
    input_size: int = INPUT_SIZE  # crop side in pixels (YOLO3D: 224; "flatten" pooling needs 224)


class MultiBinRegressor(nn.Module):
    """ResNet-18 trunk + orientation / confidence / dimension heads (module names as YOLO3D's)."""

    def __init__(self, config: MultiBinConfig | None = None):
        super().__init__()
        self.config = config = config or MultiBinConfig()
        trunk = resnet18(weights=None)
        if config.trunk == "resnet":
            trunk.fc = nn.Linear(512, 512)
            self.model = trunk
        else:
            self.model = nn.Sequential(*list(trunk.children())[:-2])
        self.orientation = _mlp(config.orientation_widths)
        self.confidence = _mlp(config.confidence_widths)
        self.dimension = _mlp(config.dimension_widths)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, 3, 224, 224) normalised crops -> unit (cos, sin) (B, bins, 2), bin logits (B, bins), residuals (B, 3)."""
        features = self.model(x)
        if self.config.trunk != "resnet":
            features = features.mean(dim=(2, 3)) if self.config.pooling == "avg" else features.flatten(1)
        orientation = F.normalize(self.orientation(features).view(-1, self.config.n_bins, 2), dim=2)
        return orientation, self.confidence(features), self.dimension(features)


def multibin_loss(orientation, confidence, dimension, bin_member, bin_sincos, dim_residual,
                  w_orientation: float = 0.4, w_dimension: float = 0.6) -> torch.Tensor:
    """Mousavian et al. eq. 5: L = w_dim L_dims + L_conf + w_orient L_loc, with YOLO3D's weights.

    L_conf: cross-entropy towards the bins that hold the angle; L_loc: -mean cos(true offset -
    predicted offset) over those bins; L_dims: squared error of the size residuals.
    """
    target_bin = bin_member.argmax(dim=1)
    conf_loss = F.cross_entropy(confidence, target_bin)
    cos_diff = (orientation * bin_sincos).sum(dim=2)  # cos(a - b) of unit vectors
    loc_loss = -(cos_diff * bin_member).sum() / bin_member.sum().clamp(min=1)
    dim_loss = F.mse_loss(dimension, dim_residual)
    return conf_loss + w_orientation * loc_loss + w_dimension * dim_loss


def _head_widths(state: dict, head: str) -> list[int]:
    keys = sorted((k for k in state if k.startswith(head + ".") and k.endswith(".weight")),
                  key=lambda k: int(k.split(".")[1]))
    if not keys:
        prefixes = sorted({k.split(".")[0] for k in state})
        raise KeyError(f"no '{head}' head in the checkpoint (its keys start with {prefixes})")
    return [int(state[keys[0]].shape[1])] + [int(state[k].shape[0]) for k in keys]


def config_from_yolo3d_state(state: dict) -> MultiBinConfig:
    """The architecture of a YOLO3D checkpoint, read from its tensor shapes."""
    widths = {h: _head_widths(state, h) for h in ("orientation", "confidence", "dimension")}
    trunk = "resnet" if "model.fc.weight" in state else "children"
    pooling = "flatten" if widths["orientation"][0] == 512 * 7 * 7 else "avg"
    return MultiBinConfig(n_bins=widths["confidence"][-1], trunk=trunk, pooling=pooling,
                          orientation_widths=widths["orientation"], confidence_widths=widths["confidence"],
                          dimension_widths=widths["dimension"], channel_order="bgr", dim_order="hwl")


class MultiBin:
    """A loaded regressor with its conventions: crops in, sizes (wlh) and local angles alpha out."""

    def __init__(self, model: MultiBinRegressor, class_dims: ClassDimensions | None = None):
        self.model = model.eval()
        self.config = model.config
        self.class_dims = class_dims  # sizes the residuals were trained against; None -> the caller's

    @classmethod
    def load(cls, path: str, device: str = "cpu") -> "MultiBin":
        """Load our checkpoint format or YOLO3D's (see the module docstring)."""
        if not os.path.isfile(path):
            raise FileNotFoundError(f"no MultiBin regressor checkpoint at {path!r}: pass the path of a checkpoint "
                                    f"written by openemma-train-regressor or a YOLO3D resnet18.pkl")
        ckpt = torch.load(path, map_location=device, weights_only=True)
        if isinstance(ckpt, dict) and ckpt.get("format") == FORMAT:
            config = MultiBinConfig(**ckpt["config"])
            state = {k: v.float() for k, v in ckpt["state_dict"].items()}
            dims = ClassDimensions({k: np.asarray(v) for k, v in ckpt["class_wlh"].items()})
        else:
            state = ckpt.get("model_state_dict", ckpt) if isinstance(ckpt, dict) else None
            if not isinstance(state, dict) or not any(k.startswith("orientation.") for k in state):
                raise ValueError(f"{path!r} is neither an {FORMAT} checkpoint nor a YOLO3D one "
                                 f"(a dict with 'model_state_dict' holding orientation/confidence/dimension heads)")
            config, dims = config_from_yolo3d_state(state), None
        model = MultiBinRegressor(config)
        model.load_state_dict(state)
        return cls(model.to(device), dims)

    @classmethod
    def demo(cls, device: str = "cpu") -> "MultiBin":
        """The bundled demo regressor (trained on synthetic crops only)."""
        return cls.load(str(DEMO_REGRESSOR), device)

    def save(self, path: str, half: bool = True) -> None:
        """Write our format; float16 halves the file (a ResNet-18 is 45 MB in float32)."""
        state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in self.model.state_dict().items()}
        means = self.class_dims.means_wlh if self.class_dims else {}
        class_wlh = {k: np.asarray(v, float).tolist() for k, v in means.items()}
        torch.save({"format": FORMAT, "config": asdict(self.config), "class_wlh": class_wlh, "state_dict": state}, path)

    def crops(self, image_rgb: np.ndarray, boxes_xyxy: np.ndarray) -> torch.Tensor:
        """(N, 3, S, S) normalised crops of the 2D boxes, in the size and channel order the model was trained on."""
        return crops_tensor(image_rgb, boxes_xyxy, bgr=self.config.channel_order == "bgr", size=self.config.input_size)

    @torch.no_grad()
    def predict(self, image_rgb: np.ndarray, boxes_xyxy, categories: list[str],
                class_dims: ClassDimensions | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Sizes wlh (N, 3) and local angles alpha (N,) of the objects in the 2D boxes.

        Residuals are added to the class sizes stored with the checkpoint, else to `class_dims`
        (for YOLO3D checkpoints, whose KITTI averages are not stored).
        """
        boxes = np.asarray(boxes_xyxy, dtype=float).reshape(-1, 4)
        if len(boxes) == 0:
            return np.zeros((0, 3)), np.zeros(0)
        own = self.class_dims is not None and self.class_dims.means_wlh
        dims = self.class_dims if own else (class_dims or ClassDimensions())
        device = next(self.model.parameters()).device
        orientation, confidence, residual = self.model(self.crops(image_rgb, boxes).to(device))
        residual = residual.cpu().numpy().astype(float)
        if self.config.dim_order == "hwl":
            residual = residual[:, [1, 2, 0]]
        base = np.stack([dims.wlh(c) for c in categories])
        wlh = np.maximum(base + residual, 0.05)
        alpha = decode_alpha(confidence.cpu().numpy(), orientation.cpu().numpy())
        return wlh, alpha


def crop_boxes(image_rgb: np.ndarray, boxes_xyxy: np.ndarray, size: int = INPUT_SIZE) -> np.ndarray:
    """(N, size, size, 3) uint8 crops of the 2D boxes (pixels, clipped to the image), resized bicubically."""
    h, w = image_rgb.shape[:2]
    out = np.empty((len(boxes_xyxy), size, size, 3), dtype=np.uint8)
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes_xyxy, dtype=float)):
        xa, ya = int(np.clip(np.floor(x0), 0, w - 1)), int(np.clip(np.floor(y0), 0, h - 1))
        xb, yb = int(np.clip(np.ceil(x1), xa + 1, w)), int(np.clip(np.ceil(y1), ya + 1, h))
        out[i] = cv2.resize(image_rgb[ya:yb, xa:xb], (size, size), interpolation=cv2.INTER_CUBIC)
    return out


def normalise(crops_uint8, bgr: bool = False) -> torch.Tensor:
    """(N, H, W, 3) uint8 RGB crops -> (N, 3, H, W) ImageNet-normalised float input, channels as trained."""
    x = torch.as_tensor(np.ascontiguousarray(crops_uint8[..., ::-1] if bgr else crops_uint8)).float() / 255.0
    x = (x - torch.from_numpy(IMAGENET_MEAN)) / torch.from_numpy(IMAGENET_STD)
    return x.permute(0, 3, 1, 2).contiguous()


def crops_tensor(image_rgb: np.ndarray, boxes_xyxy: np.ndarray, bgr: bool = False,
                 size: int = INPUT_SIZE) -> torch.Tensor:
    """Model input for the 2D boxes of an RGB image: crop, resize, ImageNet-normalise."""
    return normalise(crop_boxes(image_rgb, boxes_xyxy, size), bgr)
