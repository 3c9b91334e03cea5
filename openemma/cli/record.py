"""`openemma-record`: demo videos, paper figures and rerun / Foxglove files of a scene, with no browser.

    openemma-record --scene demo-braking --out demo.mp4                  # plans with the kinematic baseline
    openemma-record --scene scene-0103 --dataroot /data/nuscenes --results runs/qwen --out qwen.mp4
    openemma-record --scene demo-braking --keyframe 20 --out figure.png --width 3840 --height 2160
    openemma-record --scene scene-0103 --dataroot /data/nuscenes --results runs/qwen --grounding --out marks.mp4
    openemma-record --scene scene-0001 --out scene.rrd                   # rerun scene.rrd
    openemma-record --results runs/ --dataroot /data/nuscenes --out runs.mcap   # every run, in Foxglove
    openemma-record --rollout runs/cl-kinematic --scene scene-0001 --out rollout.mp4   # a closed-loop rollout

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
from openemma.evaluation.compare import load_results, load_runs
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


OUTPUT_KINDS = ("mp4", "png", "rrd", "mcap")


@dataclasses.dataclass
class RecordArgs:
    """Record a scene as an mp4 (H.264 where available), one keyframe as a PNG figure, or a scene's (or a
    results file's) keyframes and runs as a rerun .rrd or a Foxglove .mcap."""
    scene: str | None = None
    """The scene; .rrd and .mcap may leave it out to take the keyframes of --results."""
    out: Path = Path("demo.mp4")
    """.mp4 for a video of the keyframes --from..--to, .png for a figure of --keyframe, .rrd (rerun) or .mcap
    (Foxglove) for the keyframes --from..--to with every run of --results."""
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
    grounding: bool = False
    """.mp4 and .png: the reasoning's grounding marks (docs/grounding.md): the boxes it names outlined with
    their mention numbers, the boxes it should have named dashed in orange, and in the text strip the named
    objects numbered and the ones not in view struck through."""
    detected_boxes: bool = False
    """.rrd and .mcap: add the detector's 3D boxes (the demo detector unless --detector-weights)."""
    detector_weights: Path | None = None
    rollout: Path | None = None
    """A closed-loop output folder (`openemma-eval closed-loop --out`): an .mp4 of one of its rollouts, one frame
    per step (a .png: the step --keyframe), the rollout of --scene (its last one) or --select (a rollout id);
    default: the last one written. No dataset is read: the steps' rendered frames are in the folder."""

    @property
    def kind(self) -> str:
        """What --out asks for, from its suffix."""
        kind = self.out.suffix.lower().lstrip(".")
        if kind not in OUTPUT_KINDS:
            raise ValueError(f"--out {self.out.name}: the file's suffix says what to write, one of "
                             f"{', '.join('.' + k for k in OUTPUT_KINDS)}")
        return kind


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


def keyframe_range(args: RecordArgs, tokens: list[str]) -> list[str]:
    """The scene's keyframes --from..--to (inclusive; --to past the end stops at the last)."""
    last = len(tokens) - 1 if args.to_keyframe is None else min(args.to_keyframe, len(tokens) - 1)
    chosen = tokens[args.from_keyframe:last + 1]
    if not chosen:
        raise ValueError(f"no keyframes between {args.from_keyframe} and {last} in {args.scene}")
    return chosen


def record_rollout(args: RecordArgs) -> Path:
    """--rollout: the rollout's steps as a video (closed_loop.replay.write_video) or one step as a figure."""
    from openemma.closed_loop.replay import load_rollout, write_video
    if args.kind not in ("mp4", "png"):
        raise ValueError(f"--rollout makes an .mp4 (or a .png of one step), not a .{args.kind}")
    rollout = load_rollout(args.rollout, args.select or args.scene)
    layout = Layout(args.width, args.height, args.strip, bev=not args.no_bev, gt_boxes=args.gt_boxes,
                    grounding=args.grounding)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    what = f"{rollout.identity['scene']}, rollout {rollout.rollout}"
    if args.kind == "png":
        if not 0 <= args.keyframe < len(rollout.steps):
            raise ValueError(f"--keyframe {args.keyframe}: the rollout has steps 0..{len(rollout.steps) - 1}")
        from PIL import Image
        v = rollout.view(args.keyframe)
        Image.fromarray(compose(v.frame, v.motion, v.record, layout=layout, title=rollout.caption(args.keyframe))
                        ).save(args.out)
        print(terminal_text(f"wrote {args.out} ({what}, step {args.keyframe}, {args.width}x{args.height})"))
        return args.out
    n = write_video(rollout, args.out, args.fps, layout)
    ending = rollout.ending()
    print(terminal_text(f"wrote {args.out} ({what}: {n} steps, "
                        f"{'ended: ' + ending.text if ending else 'unfinished'}; {args.width}x{args.height} "
                        f"at {args.fps:g} fps)"))
    return args.out


def run(args: RecordArgs) -> Path:
    if args.rollout is not None:
        return record_rollout(args)
    if args.kind in ("rrd", "mcap"):
        if args.grounding:
            raise ValueError(f"--grounding draws on .mp4 videos and .png figures, not on .{args.kind}")
        return export(args)
    if args.scene is None:
        raise ValueError(f"--scene: which scene to record as .{args.kind}")
    ds = open_dataset(args.dataroot, args.version)
    tokens = ds.sample_tokens(args.scene)
    runs = stored_runs(args, ds)
    backbone = _backbone(args, planned_now=not runs)
    planner = Planner(backbone, PromptSet.load(args.prompts) if args.prompts else None, args.method) \
        if backbone else None
    layout = Layout(args.width, args.height, args.strip, bev=not args.no_bev, gt_boxes=args.gt_boxes,
                    grounding=args.grounding)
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
        chosen = keyframe_range(args, tokens)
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


def _backbone(args: RecordArgs, planned_now: bool):
    """--backbone's model, else the kinematic baseline when no stored run is drawn, else None (plan nothing)."""
    name = args.backbone or ("kinematic" if planned_now else None)
    return load_backbone(name, **{k: v for k, v in (("model", args.model), ("base_url", args.base_url))
                                  if v is not None}) if name else None


def export_tokens(args: RecordArgs, ds: Dataset, runs: list) -> list[str]:
    """The keyframes of an .rrd / .mcap: --scene's --from..--to, else every keyframe of the runs in the dataset,
    in scene order."""
    if args.scene is not None:
        return keyframe_range(args, ds.sample_tokens(args.scene))
    if not runs:
        raise ValueError("--scene or --results: which keyframes to write")
    wanted = {t for run in runs for t in run.records}
    tokens = [t for scene in ds.scenes() for t in ds.sample_tokens(scene.name) if t in wanted]
    if not tokens:
        raise ValueError(f"none of the {len(wanted)} keyframes of --results is in the dataset at {ds.dataroot}")
    return tokens


def export(args: RecordArgs) -> Path:
    """An .rrd or .mcap of the keyframes with every run of --results (or the inspector's, or planned now)."""
    from openemma.export import export_runs, gather_scene
    ds = open_dataset(args.dataroot, args.version)
    if args.results is not None:
        named = [(r.name, r.records.values()) for r in load_runs([args.results], args.select)]
    elif args.inspector_runs:
        records = stored_runs(args, ds)
        by_experiment: dict = {}
        for record in records.values():
            by_experiment.setdefault(record.experiment.label, []).append(record)
        named = list(by_experiment.items())
    else:
        named = []
    runs = export_runs(named)
    tokens = export_tokens(args, ds, runs)
    backbone = _backbone(args, planned_now=not runs)
    try:
        if backbone is not None:
            planner = Planner(backbone, PromptSet.load(args.prompts) if args.prompts else None, args.method)
            planned = [p.record for p in plan_records(ds, planner, tokens, maps=MapLayer(ds))]
            runs = export_runs([*((r.name, r.records.values()) for r in runs), (f"{backbone.name} · planned now", planned)])
        detect = None
        if args.detected_boxes:
            from openemma.detection import detect_frame, load_detector
            detector = load_detector(args.detector_weights)
            detect = lambda frame: [lifted.box for lifted in detect_frame(detector, frame)[0]]  # noqa: E731
        scene = gather_scene(ds, tokens, runs, detect)
        if args.kind == "rrd":
            from openemma.export.rerun_export import write_rrd as write
        else:
            from openemma.export.mcap_export import write_mcap as write
        write(scene, args.out)
    finally:
        if backbone is not None:
            backbone.close()
    print(terminal_text(f"wrote {args.out} ({len(tokens)} keyframes, {len(runs)} run{'s' * (len(runs) != 1)}"
                        f"{', detected boxes' if args.detected_boxes else ''})"))
    return args.out


def main() -> None:
    args = tyro.cli(RecordArgs)
    configure_logging("openemma-record", verbose=bool(os.environ.get("OPENEMMA_VERBOSE")))
    try:
        run(args)
    except (DatasetError, BackboneError, PromptError, FileNotFoundError, ValueError, RuntimeError) as exc:
        sys.exit(terminal_text(f"openemma-record: {exc}"))


if __name__ == "__main__":
    main()
