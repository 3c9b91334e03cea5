"""`openemma-record`: demo videos and paper figures of a scene, with no browser.

    openemma-record --scene demo-braking --out demo.mp4                  # plans with the kinematic baseline
    openemma-record --scene scene-0103 --dataroot /data/nuscenes --results runs/qwen --out qwen.mp4
    openemma-record --scene demo-braking --keyframe 20 --out figure.png --width 3840 --height 2160

Each keyframe's run comes from a results file (`--results`), else from the inspector's stored
runs (`--inspector-runs`), else the planner runs with `--backbone`. A keyframe with no stored run
is planned when a backbone is given and drawn without a prediction otherwise.
"""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

import tyro

from openemma.backbones import BackboneError, load_backbone
from openemma.paths import inspector_runs_path
from openemma.evaluation.compare import load_results
from openemma.render.composition import Layout, compose
from openemma.data import Dataset, DatasetError, open_dataset
from openemma.data.maps import MapLayer
from openemma.planner import Planner
from openemma.prompts import PromptError, PromptSet
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import read_records
from openemma.evaluation.terminal import terminal_text
from openemma.logs import configure_logging
from openemma.render.video import VideoWriter


@dataclasses.dataclass
class RecordArgs:
    """Record a scene as an mp4 (H.264 where available), or one keyframe as a PNG figure."""
    scene: str
    out: Path = Path("demo.mp4")
    """.mp4 for a video of the keyframes --from..--to, .png for a figure of --keyframe."""
    dataroot: Path | None = None
    """nuScenes dataroot; default: the bundled demo dataset."""
    version: str = "v1.0-mini"
    from_keyframe: int = 0
    to_keyframe: int | None = None
    """Last keyframe (inclusive); default: the scene's last."""
    keyframe: int = 0
    """The keyframe of a .png figure."""
    results: Path | None = None
    """A results.jsonl (or its folder) to draw the stored runs from."""
    select: str | None = None
    """When the results file holds several experiments: a substring of the one to draw."""
    inspector_runs: bool = False
    """Draw the latest run the inspector stored for each keyframe."""
    backbone: str | None = None
    """Plan keyframes without a stored run with this backbone (default: kinematic when no runs are given)."""
    model: str | None = None
    base_url: str | None = None
    method: str = "openemma"
    prompts: Path | None = None
    fps: float = 2.0
    """Frames per second; 2 is real time for nuScenes keyframes."""
    width: int = 1920
    height: int = 1080
    strip: float = 0.30
    """Share of the height for the text strip."""
    no_bev: bool = False
    gt_boxes: bool = False
    """Draw every annotated box on the camera image."""


def stored_runs(args: RecordArgs, ds: Dataset) -> dict[str, RunRecord]:
    """sample token -> record, from --results or the inspector's runs (latest wins)."""
    if args.results is not None:
        records, _ = load_results(args.results, args.select)
    elif args.inspector_runs:
        path = inspector_runs_path(ds.dataroot, ds.version)
        if not path.is_file():
            raise FileNotFoundError(f"the inspector has stored no runs for this dataset yet ({path})")
        records, _ = read_records(path)
    else:
        return {}
    return {r.sample_token: r for r in records}


def records_for(ds: Dataset, tokens: list[str], runs: dict[str, RunRecord], planner: Planner | None,
                maps: MapLayer):
    """Each keyframe's frame, ego motion, run (stored or planned now, with its collision and off-road
    checks) and map (None without a map expansion)."""
    for token in tokens:
        frame, motion = ds.frame(token), ds.ego_motion(token)
        frame_map = maps.frame_map(frame)
        record = runs.get(token)
        if record is None and planner is not None:
            (planned,) = plan_records(ds, planner, [token], maps=maps, views=[(frame, motion)])
            record = planned.record
        yield frame, motion, record, frame_map


def run(args: RecordArgs) -> Path:
    ds = open_dataset(args.dataroot, args.version)
    tokens = ds.sample_tokens(args.scene)
    runs = stored_runs(args, ds)
    backbone_name = args.backbone or (None if runs else "kinematic")
    backbone = load_backbone(backbone_name, **{k: v for k, v in (("model", args.model), ("base_url", args.base_url))
                                               if v is not None}) if backbone_name else None
    planner = Planner(backbone, PromptSet.load(args.prompts) if args.prompts else None, args.method) \
        if backbone else None
    layout = Layout(args.width, args.height, args.strip, bev=not args.no_bev, gt_boxes=args.gt_boxes)
    maps = MapLayer(ds)
    try:
        if args.out.suffix.lower() == ".png":
            if not 0 <= args.keyframe < len(tokens):
                raise ValueError(f"--keyframe {args.keyframe} is outside {args.scene} (0..{len(tokens) - 1})")
            ((frame, motion, record, frame_map),) = records_for(ds, [tokens[args.keyframe]], runs, planner, maps)
            from PIL import Image
            args.out.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(compose(frame, motion, record, layout=layout, frame_map=frame_map)).save(args.out)
            print(terminal_text(f"wrote {args.out} ({args.scene} keyframe {args.keyframe}, {args.width}x{args.height}, "
                                f"{'a stored run' if tokens[args.keyframe] in runs else 'planned now' if record else 'no run'})"))
            return args.out
        last = len(tokens) - 1 if args.to_keyframe is None else min(args.to_keyframe, len(tokens) - 1)
        chosen = tokens[args.from_keyframe:last + 1]
        if not chosen:
            raise ValueError(f"no keyframes between {args.from_keyframe} and {last} in {args.scene}")
        with VideoWriter(args.out, args.fps, (args.width, args.height)) as video:
            for i, (frame, motion, record, frame_map) in enumerate(records_for(ds, chosen, runs, planner, maps)):
                video.write(compose(frame, motion, record, layout=layout, frame_map=frame_map))
                print("\r" + terminal_text(f"{args.out}: frame {i + 1}/{len(chosen)}"), end="", flush=True)
        print(terminal_text(f"\nwrote {args.out} ({len(chosen)} frames, {video.codec}, {args.width}x{args.height} "
                            f"at {args.fps:g} fps)"))
        return args.out
    finally:
        if backbone is not None:
            backbone.close()


def main() -> None:
    args = tyro.cli(RecordArgs)
    configure_logging("openemma-record", verbose=bool(os.environ.get("OPENEMMA_VERBOSE")))
    try:
        run(args)
    except (DatasetError, BackboneError, PromptError, FileNotFoundError, ValueError) as exc:
        sys.exit(terminal_text(f"openemma-record: {exc}"))


if __name__ == "__main__":
    main()
