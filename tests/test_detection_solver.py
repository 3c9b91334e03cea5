"""The 2D-3D box constraint on randomly drawn boxes and cameras."""
import itertools

import numpy as np
import pytest

from openemma.detection import fit_translation, solve_translation
from openemma.detection.boxes2d import project_boxes
from openemma.detection.solver import border_edges
from openemma.geometry import box_corners, project_points, rot_z

IMAGE_WH = (1600, 900)


def random_camera(rng):
    f = rng.uniform(800, 1600)
    K = np.array([[f, 0, rng.uniform(700, 900)], [0, f * rng.uniform(0.98, 1.02), rng.uniform(400, 500)], [0, 0, 1.0]])
    # a camera looking forward (ego x) with some pitch and roll: R_cam_ego
    R_cam_ego = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    pitch, roll = rng.uniform(-0.1, 0.1, 2)
    Rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
    Rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1]])
    return K, Rz @ Rx @ R_cam_ego


def random_box(rng, R_cam_ego, depth_range=(6.0, 60.0)):
    wlh = rng.uniform([0.4, 0.4, 0.8], [3.0, 12.0, 4.0])
    R_cam_box = R_cam_ego @ rot_z(rng.uniform(-np.pi, np.pi))
    z = rng.uniform(*depth_range)
    center = np.array([rng.uniform(-0.4, 0.4) * z, rng.uniform(-0.05, 0.15) * z, z])
    return wlh, R_cam_box, center


def tight_box(center, wlh, R_cam_box, K):
    uv, _ = project_points(box_corners(center, wlh, R_cam_box), K)
    return np.concatenate([uv.min(0), uv.max(0)])


def test_exact_without_noise():
    rng = np.random.default_rng(0)
    for _ in range(200):
        K, R_cam_ego = random_camera(rng)
        wlh, R, center = random_box(rng, R_cam_ego)
        fit = fit_translation(tight_box(center, wlh, R, K), wlh, R, K)
        np.testing.assert_allclose(fit.center_cam, center, atol=1e-6 * center[2])
        assert fit.error_px < 1e-6
        assert fit.edges_used == ("xmin", "ymin", "xmax", "ymax") and not fit.used_depth_prior


def test_the_chosen_corners_touch_their_edges():
    rng = np.random.default_rng(1)
    K, R_cam_ego = random_camera(rng)
    wlh, R, center = random_box(rng, R_cam_ego)
    box = tight_box(center, wlh, R, K)
    fit = fit_translation(box, wlh, R, K)
    uv, _ = project_points(box_corners(fit.center_cam, wlh, R), K)
    touching = [uv[fit.corner_of_edge[0], 0], uv[fit.corner_of_edge[1], 1], uv[fit.corner_of_edge[2], 0],
                uv[fit.corner_of_edge[3], 1]]
    np.testing.assert_allclose(touching, box, atol=1e-6)


def solve_loop(box, wlh, R_cam_box, K) -> tuple[np.ndarray, float]:
    """The unvectorised reference: one least-squares solve and reprojection per assignment
    (also the baseline of benchmarks/detection_bench.py)."""
    offsets = box_corners(np.zeros(3), wlh, R_cam_box)
    rows = [K[0] - box[0] * K[2], K[1] - box[1] * K[2], K[0] - box[2] * K[2], K[1] - box[3] * K[2]]
    A = np.array([r / np.linalg.norm(r) for r in rows])
    best, best_err = None, np.inf
    for assign in itertools.product(range(8), repeat=4):
        b = np.array([-A[e] @ offsets[c] for e, c in enumerate(assign)])
        T = np.linalg.lstsq(A, b, rcond=None)[0]
        corners = offsets + T
        if corners[:, 2].min() <= 0.1:
            continue
        uv, _ = project_points(corners, K)
        err = np.sqrt(np.mean((np.concatenate([uv.min(0), uv.max(0)]) - box) ** 2))
        if err < best_err:
            best, best_err = T, err
    return best, best_err


def test_matches_a_per_assignment_lstsq_loop():
    """The vectorised enumeration picks what solving each of the 4096 systems one by one picks."""
    rng = np.random.default_rng(2)
    for _ in range(3):
        K, R_cam_ego = random_camera(rng)
        wlh, R, center = random_box(rng, R_cam_ego)
        box = tight_box(center, wlh, R, K) + rng.normal(0, 2.0, 4)
        best, best_err = solve_loop(box, wlh, R, K)
        fit = fit_translation(box, wlh, R, K)
        np.testing.assert_allclose(fit.center_cam, best, atol=1e-9)
        assert fit.error_px == pytest.approx(best_err, rel=1e-9)


def test_bounded_error_with_pixel_noise():
    rng = np.random.default_rng(3)
    rel = []
    for _ in range(200):
        K, R_cam_ego = random_camera(rng)
        wlh, R, center = random_box(rng, R_cam_ego, (8.0, 40.0))
        box = tight_box(center, wlh, R, K)
        if min(box[2] - box[0], box[3] - box[1]) < 40:
            continue  # noise of 1 px on a tiny box is a large relative error; that is not what is tested
        noisy = box + rng.normal(0.0, 1.0, 4)
        rel.append(np.linalg.norm(solve_translation(noisy, wlh, R, K) - center) / center[2])
    rel = np.array(rel)
    assert len(rel) > 100
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.05


def test_truncated_boxes_drop_border_edges():
    """A box cut by the image border: the border edge is no constraint, the others still fix the centre."""
    rng = np.random.default_rng(4)
    K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1.0]])
    R_cam_ego = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    n = 0
    while n < 50:
        wlh = rng.uniform([1.5, 3.5, 1.4], [2.5, 6.0, 2.0])
        R = R_cam_ego @ rot_z(rng.uniform(-np.pi, np.pi))
        z = rng.uniform(6.0, 25.0)
        center = np.array([rng.choice([-1, 1]) * rng.uniform(0.45, 0.75) * z, rng.uniform(0.02, 0.08) * z, z])
        view = project_boxes(box_corners(center, wlh, R)[None], K, IMAGE_WH)
        box = view.box_xyxy[0]
        if not view.in_view[0] or view.visible_fraction[0] < 0.2 or border_edges(box, IMAGE_WH).sum() != 1:
            continue
        n += 1
        fit = fit_translation(box, wlh, R, K, image_size_wh=IMAGE_WH)
        assert len(fit.edges_used) == 3
        np.testing.assert_allclose(fit.center_cam, center, atol=1e-6 * z)
        # treating the clipped border as a real edge puts the box in the wrong place
        naive = solve_translation(box, wlh, R, K)
        assert np.linalg.norm(naive - center) > 0.05


def test_two_edges_left_use_the_depth_prior():
    K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1.0]])
    R = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]]) @ rot_z(0.4)
    wlh = np.array([2.0, 5.0, 1.8])
    center = np.array([4.0, 1.6, 7.0])  # close and to the right: cut by the right and bottom borders
    view = project_boxes(box_corners(center, wlh, R)[None], K, IMAGE_WH)
    box = view.box_xyxy[0]
    with pytest.raises(ValueError, match="depth_prior_m"):
        fit_translation(box, wlh, R, K, image_size_wh=IMAGE_WH)
    fit = fit_translation(box, wlh, R, K, image_size_wh=IMAGE_WH, depth_prior_m=center[2])
    assert fit.used_depth_prior and len(fit.edges_used) == 2
    np.testing.assert_allclose(fit.center_cam, center, atol=1e-6)
    off = fit_translation(box, wlh, R, K, image_size_wh=IMAGE_WH, depth_prior_m=center[2] * 1.1)
    assert np.linalg.norm(off.center_cam - center) < 0.2 * center[2]  # a wrong prior degrades, not breaks
