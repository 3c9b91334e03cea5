"""The MultiBin regressor: angle coding, loss, checkpoints in our format and in YOLO3D's."""
import numpy as np
import pytest
import torch

from openemma.detection.dimensions import ClassDimensions
from openemma.detection.multibin import (IMAGENET_MEAN, IMAGENET_STD, MultiBin, MultiBinConfig, MultiBinRegressor,
                                         config_from_yolo3d_state, decode_alpha, encode_alpha, multibin_loss)
from openemma.detection.orientation import wrap_angle


def test_alpha_coding_round_trip():
    alpha = np.linspace(-np.pi, np.pi, 73, endpoint=False)
    member, sincos = encode_alpha(alpha)
    assert member.shape == (73, 2) and sincos.shape == (73, 2, 2)
    assert (member.sum(1) >= 1).all()  # every angle has a bin, angles near a border have both
    near_border = np.minimum(np.abs(alpha), np.pi - np.abs(alpha)) <= 0.1  # bins meet at alpha = 0 and pi
    np.testing.assert_array_equal(member.sum(1) == 2, near_border)
    np.testing.assert_allclose(wrap_angle(decode_alpha(member, sincos) - alpha), 0, atol=1e-6)  # float32 targets


def test_loss_is_minimal_at_the_targets():
    alpha = np.array([0.3, -2.0, 3.0])
    member, sincos = encode_alpha(alpha)
    residual = torch.tensor([[0.1, -0.2, 0.0]] * 3)
    member_t, sincos_t = torch.from_numpy(member), torch.from_numpy(sincos)
    perfect = multibin_loss(sincos_t, member_t * 20 - 10, residual, member_t, sincos_t, residual)
    wrong = multibin_loss(-sincos_t, -(member_t * 20 - 10), residual + 1, member_t, sincos_t, residual)
    assert float(perfect) < -0.39 and float(wrong) > float(perfect) + 2


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_a_few_steps_fit_a_tiny_batch():
    torch.manual_seed(0)
    model = MultiBinRegressor().train()
    x = torch.randn(4, 3, 64, 64)
    alpha = np.array([0.5, -1.0, 2.5, -2.9])
    member, sincos = encode_alpha(alpha)
    residual = torch.tensor([[0.2, 0.5, -0.1]] * 4)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        loss = multibin_loss(*model(x), torch.from_numpy(member), torch.from_numpy(sincos), residual)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 0.3


def test_state_dict_uses_yolo3d_names():
    """YOLO3D's ResNet18 keeps torchvision's children up to layer4 as `model.<i>` and numbered heads."""
    keys = set(MultiBinRegressor().state_dict())
    assert {"model.0.weight", "model.1.running_mean", "model.4.0.conv1.weight", "model.7.1.bn2.weight",
            "orientation.0.weight", "orientation.3.weight", "orientation.6.bias", "confidence.6.weight",
            "dimension.6.weight"} <= keys


def test_yolo3d_architecture_from_tensor_shapes():
    # the 512x7x7 flattened ResNet18 of YOLO3D (the revision OpenEMMA ships): shapes only, no values needed
    state = {"model.0.weight": torch.empty(64, 3, 7, 7),
             "orientation.0.weight": torch.empty(256, 25088), "orientation.3.weight": torch.empty(256, 256),
             "orientation.6.weight": torch.empty(4, 256),
             "confidence.0.weight": torch.empty(256, 25088), "confidence.3.weight": torch.empty(2, 256),
             "dimension.0.weight": torch.empty(512, 25088), "dimension.3.weight": torch.empty(512, 512),
             "dimension.6.weight": torch.empty(3, 512)}
    config = config_from_yolo3d_state(state)
    assert (config.trunk, config.pooling, config.n_bins) == ("children", "flatten", 2)
    assert config.confidence_widths == [25088, 256, 2] and config.dimension_widths == [25088, 512, 512, 3]
    assert (config.channel_order, config.dim_order) == ("bgr", "hwl")
    full = dict(state, **{"model.fc.weight": torch.empty(512, 512)})
    full["orientation.0.weight"] = torch.empty(256, 512)
    assert config_from_yolo3d_state(full).trunk == "resnet"


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_checkpoints_round_trip(tmp_path):
    torch.manual_seed(0)
    image = np.random.default_rng(0).integers(0, 255, (90, 160, 3), dtype=np.uint8)
    boxes = np.array([[10, 20, 60, 70], [100.5, 10.2, 159.9, 89.9]])
    cats = ["vehicle.car", "human.pedestrian.adult"]

    # a YOLO3D-format file: {"model_state_dict": ...} of a BGR, KITTI-(h, w, l) model
    yolo3d = MultiBinRegressor(MultiBinConfig(confidence_widths=[512, 256, 2], dimension_widths=[512, 512, 512, 3],
                                              channel_order="bgr", dim_order="hwl"))
    path = tmp_path / "resnet18.pkl"
    torch.save({"epoch": 10, "model_state_dict": yolo3d.state_dict(), "optimizer_state_dict": {}}, path)
    loaded = MultiBin.load(str(path))
    assert loaded.class_dims is None and loaded.config.channel_order == "bgr"
    wlh, alpha = loaded.predict(image, boxes, cats, ClassDimensions())
    with torch.no_grad():
        o, c, d = yolo3d.eval()(loaded.crops(image, boxes))
    expected = np.stack([ClassDimensions().wlh(k) for k in cats]) + d.numpy()[:, [1, 2, 0]]
    np.testing.assert_allclose(wlh, np.maximum(expected, 0.05), rtol=1e-5)
    np.testing.assert_allclose(alpha, decode_alpha(c.numpy(), o.numpy()), atol=1e-6)
    # it sees BGR crops (ImageNet statistics applied in that order, as YOLO3D trains), ours RGB
    mean, std = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
    pixels_bgr = loaded.crops(image, boxes) * std + mean
    pixels_rgb = MultiBin(MultiBinRegressor()).crops(image, boxes) * std + mean
    assert torch.allclose(pixels_bgr, pixels_rgb[:, [2, 1, 0]], atol=1e-5)

    # ours: float16 on disk, the class sizes travel with it
    dims = ClassDimensions({"vehicle.car": np.array([2.0, 4.5, 1.6])})
    ours = MultiBin(MultiBinRegressor(), dims)
    out = tmp_path / "multibin.pt"
    ours.save(str(out))
    assert out.stat().st_size < 25e6
    back = MultiBin.load(str(out))
    np.testing.assert_allclose(back.class_dims.wlh("vehicle.car"), [2.0, 4.5, 1.6])
    a, b = ours.predict(image, boxes[:1], cats[:1]), back.predict(image, boxes[:1], cats[:1])
    np.testing.assert_allclose(a[0], b[0], atol=2e-2)


def test_missing_or_foreign_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="openemma-train-regressor"):
        MultiBin.load(str(tmp_path / "nope.pt"))
    torch.save({"something": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="neither"):
        MultiBin.load(str(tmp_path / "other.pt"))
