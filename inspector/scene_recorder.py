"""3D recordings of a scene's timeline: a `.viser` file the viser client plays back, a
self-contained HTML page around it, and a camera-path video captured from a browser.

The `.viser` file is made without any browser: a private viser server with no clients draws the
same SceneLayers the inspector uses (the map among them) while a scene serializer records the
messages, one keyframe every 1/fps seconds, with the intent and L2s as an in-scene label. A recording
holds no GUI, so that label is a scene node: it hangs in the sky far ahead (REASONING_LABEL_EGO_M), at
the top of the player's starting chase view, above the road and everything on it.
"""
from __future__ import annotations

import base64
import contextlib
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from openemma.data import Dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.records import RunRecord
from openemma.geometry import wxyz_of
from openemma.render.composition import l2_text
from openemma.render.video import VideoWriter

from .access import AccessPolicy, guarded_viser_server, new_token
from .frames import build_view
from .layers import SceneLayers, carry_camera
from .tab_types import LayerSettings
from .viser_compat import client_build_html

CHASE = {"position": (-18.0, -0.01, 14.0), "look_at": (18.0, 0.0, 0.0), "up": (0.0, 0.0, 1.0)}
# Far ahead and high: seen from CHASE it sits just above the horizon, with the sky above it for its
# text (anchored at the top), never over the road, the boxes or the trajectories.
REASONING_LABEL_EGO_M = (120.0, 0.0, 26.0)
_CLIENT_HTML = client_build_html()


def run_label(record: RunRecord | None, index: int) -> str:
    """The in-scene text of one keyframe: its number, the intent and the L2s."""
    if not record:
        return f"keyframe {index} · no run"
    intent = " ".join((record.intent or "").split())[:120]
    return f"keyframe {index} · {record.backbone} · {l2_text(record)}" + (f"\n{intent}" if intent else "")


def record_viser(ds: Dataset, scene_name: str, records: dict[str, RunRecord], out: Path, fps: float = 2.0,
                 settings: LayerSettings | None = None,
                 on_progress: Callable[[int, int], None] | None = None) -> Path:
    """Write `out` (.viser): the scene's keyframes with LiDAR, boxes, trajectories and the reasoning label."""
    settings = settings or LayerSettings(box_labels=False)
    tokens = ds.sample_tokens(scene_name)
    # a private server only to serialize the scene, which no page may open (no banner either)
    server = guarded_viser_server(AccessPolicy.for_bind("127.0.0.1", token=new_token()), "127.0.0.1", 0)
    try:
        server.initial_camera.position = CHASE["position"]
        server.initial_camera.look_at = CHASE["look_at"]
        serializer = server.get_scene_serializer()
        layers = SceneLayers(server.scene)
        label = server.scene.add_label("/reasoning", "", position=REASONING_LABEL_EGO_M, font_screen_scale=1.1,
                                       anchor="top-center")
        maps = MapLayer(ds)
        for i, token in enumerate(tokens):
            view = build_view(ds, token, maps=maps)
            rec = records.get(token)
            pred = np.asarray(rec.trajectory_xy, float).reshape(-1, 2) if rec else None
            layers.show_frame(view, settings)
            layers.show_runs(pred, None, settings, [np.asarray(x) for x in rec.samples_xy] if rec else [])
            label.text = run_label(rec, i)
            serializer.insert_sleep(1.0 / fps)
            if on_progress:
                on_progress(i + 1, len(tokens))
        data = serializer.serialize()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    return out


def export_html(viser_file: Path, out: Path) -> Path:
    """One HTML file that plays the recording from file:// or any web server: the viser client
    with the recording embedded, handed to the client as a blob URL before it starts."""
    payload = base64.b64encode(Path(viser_file).read_bytes()).decode("ascii")
    boot = ("<script>(function(){var q=new URLSearchParams(location.search);if(q.get('playbackPath'))return;"
            f"var b=atob({json.dumps(payload)});var a=new Uint8Array(b.length);"
            "for(var i=0;i<b.length;i++)a[i]=b.charCodeAt(i);"
            "q.set('playbackPath',URL.createObjectURL(new Blob([a])));"
            "history.replaceState(null,'',location.pathname+'?'+q.toString()+location.hash);})();</script>")
    html = _CLIENT_HTML.read_text(encoding="utf-8")
    head = html.index("<head>") + len("<head>")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html[:head] + boot + html[head:], encoding="utf-8")
    return out


def camera_path_video(client: viser.ClientHandle, show_keyframe: Callable[[int], None], n_keyframes: int,
                      out: Path, size_wh: tuple[int, int] = (1280, 720), fps: float = 2.0,
                      on_progress: Callable[[int, int], None] | None = None,
                      cancelled: Callable[[], bool] = lambda: False,
                      T_ref_car: Callable[[], np.ndarray] = lambda: np.eye(4)) -> Path:
    """Replay the timeline in a connected browser with a chase camera behind the car and capture each frame;
    `T_ref_car()`: the car's pose in the 3D view's reference frame once a keyframe is shown (the identity
    in the ego frame; in the world frame the camera must follow the car)."""
    w, h = size_wh
    with VideoWriter(out, fps, (w, h)) as video:
        for i in range(n_keyframes):
            if cancelled():
                break
            show_keyframe(i)
            position, wxyz = chase_camera(T_ref_car())
            frame = client.get_render(h, w, position=tuple(position), wxyz=wxyz, fov=np.radians(55))
            video.write(np.ascontiguousarray(frame[..., :3]))
            if on_progress:
                on_progress(i + 1, n_keyframes)
    return Path(out)


def chase_camera(T_ref_car: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chase camera (CHASE, given in the car's frame) in the reference frame where the car is at
    `T_ref_car` (4x4), carried with the car (layers.carry_camera): its position (m) and orientation (wxyz,
    OpenCV axes: +z forward, +y down, upright about the car's up)."""
    cam = carry_camera(CHASE, T_ref_car)
    eye = np.asarray(cam["position"])
    z = (np.asarray(cam["look_at"]) - eye) / np.linalg.norm(np.asarray(cam["look_at"]) - eye)
    x = np.cross(z, cam["up"])
    x /= np.linalg.norm(x)
    return eye, wxyz_of(np.stack([x, np.cross(z, x), z], axis=1))


@dataclass
class Record3DArgs:
    """Write a scene's timeline as a .viser recording and a one-file HTML page that plays it."""
    scene: str
    out: Path = Path("scene.viser")
    dataroot: Path | None = None
    """nuScenes dataroot; default: the demo dataset."""
    version: str = "v1.0-mini"
    results: Path | None = None
    """Draw the runs of a results.jsonl (or its folder); default: the inspector's stored runs."""
    select: str | None = None
    """When the results file holds several experiments (backbones, methods, prompts): a substring of the one
    to draw, e.g. the backbone's name."""
    fps: float = 2.0
    """Keyframes per second of the timeline (2 is real time)."""


def main() -> None:
    import sys

    import tyro

    from openemma.data import DatasetError, open_dataset
    from openemma.evaluation.compare import load_results
    from openemma.evaluation.results_file import read_records
    from openemma.paths import inspector_runs_path

    args = tyro.cli(Record3DArgs)
    try:
        ds = open_dataset(args.dataroot, args.version)
        if args.results is not None:
            records, _ = load_results(args.results, args.select)
        else:
            path = inspector_runs_path(ds.dataroot, ds.version)
            records = read_records(path)[0] if path.is_file() else []
        out = record_viser(ds, args.scene, {r.sample_token: r for r in records}, args.out, args.fps)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        sys.exit(f"openemma-record-3d: {exc}")
    html = export_html(out, out.with_suffix(".html"))
    print(f"wrote {out} (play: any web server + viser client with ?playbackPath=) and {html} (open directly)")
