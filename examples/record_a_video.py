"""Render a few keyframes of a scene into an mp4, as `openemma-record` does.

Demonstrates: planning each keyframe (kinematic backbone) as a record (`plan_records`, what results
files and the inspector store), `compose` (the front camera with the ground-truth and
predicted corridors, a bird's-eye panel and a text strip with the intent and the L2s) and
`VideoWriter` (H.264 through imageio's ffmpeg, OpenCV's mp4v where that is missing).

    python examples/record_a_video.py --out /tmp/videos   # default: a new temporary folder
"""
import tempfile
from pathlib import Path

import tyro

from openemma.backbones import load_backbone
from openemma.data import demo_dataroot, open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.plan_records import plan_records
from openemma.planner import Planner
from openemma.render.composition import Layout, compose
from openemma.render.video import VideoWriter


def main(out: Path | None = None, scene: str = "scene-0003", first: int = 12, frames: int = 5,
         width: int = 960, height: int = 540) -> None:
    """Render keyframes first .. first + frames - 1 of a scene into one mp4.

    Args:
        out: folder for the video (default: a new temporary folder, kept).
    """
    folder = out or Path(tempfile.mkdtemp(prefix="openemma-video-"))  # kept: the video is the result
    path = folder / f"{scene}-{first}-{first + frames - 1}.mp4"
    ds = open_dataset(demo_dataroot())
    planner = Planner(load_backbone("kinematic"))
    layout = Layout(width, height)
    maps = MapLayer(ds)  # None per frame where the dataroot has no map expansion
    with VideoWriter(path, fps=2.0, size_wh=(width, height)) as video:  # 2 fps: keyframes in real time
        for token in ds.sample_tokens(scene)[first:first + frames]:
            frame, motion = ds.frame(token), ds.ego_motion(token)
            # with maps=maps the record would also hold the collision and off-road checks
            (planned,) = plan_records(ds, planner, [token], views=[(frame, motion)])
            record = planned.record
            video.write(compose(frame, motion, record, layout=layout, frame_map=maps.frame_map(frame)))
    print(f"wrote {path}: {video.n_frames} frames, {video.codec}, {width}x{height}")


if __name__ == "__main__":
    tyro.cli(main)
