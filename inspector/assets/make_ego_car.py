"""Builds inspector/assets/ego_car.glb: a low-poly model of nuScenes' ego car in the ego frame.

Renault Zoe proportions (4.08 m x 1.73 m x 1.56 m). The nuScenes ego frame has its origin at the
centre of the rear axle on the ground, x forward, z up, so the body spans x = -0.85 .. 3.23 m.
Run it again after changing a dimension:  python inspector/assets/make_ego_car.py
"""
from pathlib import Path

import numpy as np
import trimesh

LENGTH, WIDTH, HEIGHT = 4.08, 1.73, 1.56
REAR_OVERHANG, WHEELBASE, WHEEL_RADIUS = 0.85, 2.59, 0.32
BODY_RGBA, CABIN_RGBA, GLASS_RGBA, WHEEL_RGBA = (235, 238, 242, 255), (225, 230, 236, 255), (60, 80, 105, 255), (30, 30, 30, 255)


def _colored(mesh: trimesh.Trimesh, rgba) -> trimesh.Trimesh:
    mesh.visual.face_colors = np.tile(rgba, (len(mesh.faces), 1))
    return mesh


def build() -> trimesh.Trimesh:
    x_mid = LENGTH / 2 - REAR_OVERHANG
    lower_h = 0.72
    body = trimesh.creation.box(extents=(LENGTH, WIDTH, lower_h - 0.18))
    body.apply_translation((x_mid, 0.0, 0.18 + (lower_h - 0.18) / 2))
    cabin = trimesh.creation.box(extents=(2.3, WIDTH - 0.12, HEIGHT - lower_h))
    cabin.apply_translation((x_mid - 0.25, 0.0, lower_h + (HEIGHT - lower_h) / 2))
    windscreen = trimesh.creation.box(extents=(0.05, WIDTH - 0.2, (HEIGHT - lower_h) * 0.75))
    windscreen.apply_translation((x_mid - 0.25 + 1.16, 0.0, lower_h + (HEIGHT - lower_h) * 0.45))
    parts = [_colored(body, BODY_RGBA), _colored(cabin, CABIN_RGBA), _colored(windscreen, GLASS_RGBA)]
    for x in (0.0, WHEELBASE):
        for y in (-(WIDTH / 2 - 0.12), WIDTH / 2 - 0.12):
            wheel = trimesh.creation.cylinder(radius=WHEEL_RADIUS, height=0.24, sections=20)
            wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
            wheel.apply_translation((x, y, WHEEL_RADIUS))
            parts.append(_colored(wheel, WHEEL_RGBA))
    return trimesh.util.concatenate(parts)


if __name__ == "__main__":
    out = Path(__file__).with_name("ego_car.glb")
    build().export(out)
    print(f"wrote {out} ({out.stat().st_size} bytes)")
