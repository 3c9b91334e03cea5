"""`openemma-eval closed-loop`: the planner drives the demo world, which renders what it sees next.

    openemma-eval closed-loop --out runs/cl-kinematic                         # every demo scene, log replay
    openemma-eval closed-loop --traffic reactive --scenes scene-0001 --out runs/cl-reactive
    openemma-eval closed-loop --backbone oracle --out runs/cl-oracle          # the logged future: the upper bound
    openemma-eval closed-loop --backbone qwen2-vl-7b --ego-model bicycle --max-steps 12 --out runs/cl-qwen

Writes `rollouts.jsonl` (a line per step and per finished rollout; running again resumes), `summary.json`
(the rows per backbone and method, and each rollout's scores) and `summary.md`. docs/closed-loop.md explains
the loop and the scores.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Literal

import tyro

from openemma.backbones import BACKBONES, BackboneError, load_backbone
from openemma.closed_loop.ego_model import EgoModel
from openemma.closed_loop.oracle import OraclePlanner
from openemma.closed_loop.rollout_file import ROLLOUTS, RolloutFile
from openemma.closed_loop.runner import DEMO_SCENES, DEMO_SEED, ClosedLoop, RolloutSpec
from openemma.closed_loop.scores import summary_markdown, summary_rows
from openemma.closed_loop.traffic import TrafficMode
from openemma.evaluation.plan_records import load_detect
from openemma.evaluation.runner import DeadlineExceeded, FolderBusy, WriteFailed, folder_lock
from openemma.evaluation.terminal import terminal_text
from openemma.logs import configure_logging
from openemma.planner import Method, Planner
from openemma.planner.settings import RunSettings
from openemma.prompts import PromptError, PromptSet

SUMMARY_JSON, SUMMARY_MD = "summary.json", "summary.md"
ORACLE = "oracle"


@dataclasses.dataclass
class ClosedLoopArgs:
    """Closed-loop rollouts on the demo scenes: render at the executed pose, plan, execute 0.5 s, repeat."""
    out: Path = Path("runs/closed-loop")
    """Output folder; running again into it resumes unfinished rollouts and keeps finished ones."""
    wait: bool = False
    """When another run is writing --out: wait for it to end (default: refuse, naming it)."""
    scenes: tuple[str, ...] = ()
    """Demo scenes to drive (default: all four)."""
    start_keyframe: int = 2
    """Keyframe each rollout starts at (its logged history before it: 2 = 1 s)."""
    max_steps: int | None = None
    """Steps of 0.5 s at most per rollout (default: to the scene's last keyframe)."""
    traffic: TrafficMode = "log"
    """Other road users: log (replayed as scripted, non-reactive) or reactive (vehicles behind keep a gap with IDM,
    pedestrians wait for the ego)."""
    ego_model: EgoModel = "convention"
    """How a plan's first 0.5 s is executed: convention (integrated as the method's convention does) or bicycle
    (a kinematic bicycle with acceleration and steering-rate limits)."""
    keep_going_off_road: bool = False
    """Do not end a rollout when the ego leaves the drivable area (off-road time is still counted)."""
    seed: int = DEMO_SEED
    """The demo world's seed (the demo dataset's is 0)."""
    sensors: bool = True
    """Render the camera image and LiDAR sweep at each step; --no-sensors for planners that read neither (the
    kinematic baseline, oracle): frames then have poses and boxes only, and a step costs a tenth."""
    backbone: str = "kinematic"
    """Any openemma backbone, or oracle (the logged future: an upper bound and a check of the loop)."""
    model: str | None = None
    base_url: str | None = None
    api_key_env: str | None = None
    max_new_tokens: int | None = None
    timeout: float | None = None
    max_retries: int | None = None
    step_deadline: float | None = None
    """Seconds one step's planning may take (all stages and retries); past it the rollout stops there (resumable)."""
    method: Method = "openemma"
    prompts: Path | None = None
    retries: int = 2
    n_images: int = 1
    """Keyframes sent as images (the rollout's own past frames; 1 = the current one)."""
    detections: Literal["none", "gt", "detector"] = "none"
    """Fill {detections} from the rendered frame's annotations (gt) or the detector."""
    detector_weights: Path | None = None
    n_samples: int = 1
    sample_temperature: float = 0.7
    sample_stage1: bool = False
    decoding_temperature: float = 0.0
    carry_intent: bool = False
    """Feed each step's stated intent to the next step ({previous_intent})."""


def say(text: object, file=None) -> None:
    """Print a line that may hold text from files or servers, its control characters escaped."""
    print(terminal_text(text), file=file or sys.stdout, flush=True)


def _backbone_options(args: ClosedLoopArgs) -> dict:
    opts = dict(model=args.model, base_url=args.base_url, api_key_env=args.api_key_env,
                max_new_tokens=args.max_new_tokens, timeout_s=args.timeout, max_retries=args.max_retries)
    return {k: v for k, v in opts.items() if v is not None}


def settings_of(args: ClosedLoopArgs) -> RunSettings:
    return RunSettings(args.n_images, args.detections, args.n_samples, args.sample_temperature, args.sample_stage1,
                       args.carry_intent, args.decoding_temperature)


def closed_loop(args: ClosedLoopArgs) -> int:
    """Run the rollouts of `args` into args.out (holding its lock); 0 when every rollout finished."""
    names = list(DEMO_SCENES)
    unknown = [s for s in args.scenes if s not in names]
    if unknown:
        raise ValueError(f"unknown demo scenes {unknown}; the demo has {', '.join(names)}")
    if args.backbone != ORACLE and args.backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {args.backbone!r}; choose oracle or one of: {', '.join(BACKBONES)}")
    with folder_lock(args.out, args.wait, say):
        return _drive(args, list(args.scenes) or names)


def _drive(args: ClosedLoopArgs, scenes: list[str]) -> int:
    settings = settings_of(args)
    backbone = None
    if args.backbone == ORACLE:
        planner = OraclePlanner()
    else:
        prompts = PromptSet.load(args.prompts) if args.prompts else PromptSet.default()
        backbone = load_backbone(args.backbone, **_backbone_options(args))
        planner = Planner(backbone, prompts, args.method, retries=args.retries, **settings.planner_options())
    detect = load_detect(args.detector_weights) if args.detections == "detector" else None
    file = RolloutFile(args.out / ROLLOUTS)
    failed = 0
    try:
        for scene in scenes:
            spec = RolloutSpec(scene, args.start_keyframe, args.max_steps, args.traffic, args.ego_model,
                               not args.keep_going_off_road, args.seed, args.sensors)
            try:
                outcome = ClosedLoop(spec).run(planner, args.out, settings, detect=detect, file=file,
                                               deadline_s=args.step_deadline)
            except (BackboneError, DeadlineExceeded) as exc:
                failed += 1
                say(f"{scene}: stopped by a planning error (run again to resume): {exc}", file=sys.stderr)
                continue
            sc = outcome.end["scores"]
            hits = ", ".join(f"{c['agent']} ({c['category']}, {c['kind']}) at {c['t_s']:.1f} s" for c in sc["collisions"])
            say(f"{scene}: {outcome.end['reason']} after {sc['n_steps']} steps"
                + (f" ({outcome.resumed_from} from before)" if outcome.resumed_from else "")
                + f"; route completion {sc['route_completion']:.1%}, driving score {sc['driving_score']:.3f}"
                + (f"; collisions: {hits}" if hits else ""))
    finally:
        file.close()
        if backbone is not None:
            backbone.close()
    ends = file.ends()
    rows = summary_rows(ends)
    rollouts = [{"rollout": e["rollout"], "identity": e["identity"], "reason": e["reason"], "scores": e["scores"]}
                for e in ends]
    (args.out / SUMMARY_JSON).write_text(json.dumps({"rows": rows, "rollouts": rollouts}, indent=1) + "\n")
    table = summary_markdown(rows)
    (args.out / SUMMARY_MD).write_text(table + "\n")
    say(table)
    say(f"wrote {args.out / ROLLOUTS}, {args.out / SUMMARY_JSON}, {args.out / SUMMARY_MD}")
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> None:
    """`closed-loop` as a program of its own (openemma-eval closed-loop is the same)."""
    configure_logging("openemma-eval", verbose=bool(os.environ.get("OPENEMMA_VERBOSE")))
    args = tyro.cli(ClosedLoopArgs, args=argv, prog="openemma-eval closed-loop")
    try:
        code = closed_loop(args)
    except (BackboneError, PromptError, FileNotFoundError, ValueError, FolderBusy, WriteFailed) as exc:
        sys.exit(terminal_text(f"openemma-eval closed-loop: {exc}"))
    sys.exit(code)


if __name__ == "__main__":
    main()
