"""`openemma-eval`: Table 1 for any backbone over a nuScenes split (`run`, the default subcommand), and
`openemma-eval compare A B ...`, `openemma-eval import lightemma DIR` (published runs of other frameworks), and
`openemma-eval report RESULTS... --out DIR` (a static report for a paper's readers), and `openemma-eval closed-loop`
(the planner drives the demo world, docs/closed-loop.md).

    openemma-eval --out runs/kinematic                                     # the demo dataset
    openemma-eval --dataroot /data/nuscenes --version v1.0-trainval --split val \\
        --backbone openai-compatible --model Qwen/Qwen2-VL-7B-Instruct \\
        --base-url http://127.0.0.1:8000/v1 --concurrency 16 --out runs/qwen2vl
    openemma-eval ... --base-url http://node1:8000/v1 --base-url http://node2:8000/v1 --concurrency 16
    openemma-eval compare runs/kinematic runs/qwen2vl
    openemma-eval import lightemma ../shared/lightemma-runs --out runs/lightemma
    openemma-eval report runs/kinematic runs/qwen2vl --dataroot /data/nuscenes --out report
"""
from __future__ import annotations

import dataclasses
import functools
import os
import sys
import threading
from pathlib import Path
from typing import Annotated, Literal, TypeVar

import tyro

from openemma.backbones import BACKBONES, BackboneError, Constrain, load_backbone
from openemma.backbones.registry import GENERIC
from openemma.cli.closed_loop import ClosedLoopArgs, closed_loop
from openemma.data import DatasetError, open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.baseline import baseline_records
from openemma.evaluation.compare import compare_all, load_runs
from openemma.evaluation.plan_records import load_detect, plan_records, stored_intent_before
from openemma.evaluation.ray_engine import RayPool, RayUnavailable, WorkerSpec
from openemma.evaluation.records import Experiment, RunKey, RunRecord
from openemma.evaluation.results_file import ERRORS, RESULTS, ErrorsFile, ResultsFile
from openemma.evaluation.runner import FolderBusy, Group, ServerPool, WriteFailed, folder_lock, run_samples
from openemma.evaluation.safety_scores import CollisionGeometry
from openemma.evaluation.samples import eligible_samples, select_scenes
from openemma.evaluation.summary import (
    BASELINE_JSON,
    DEFAULT_PRINTED,
    summary_markdown,
    unresolved_errors,
    write_summary,
)
from openemma.evaluation.terminal import terminal_text
from openemma.logs import configure_logging
from openemma.metrics import ConventionName
from openemma.planner import METHOD_SPECS, Method, Planner
from openemma.planner.settings import RunSettings, parse_ablation_flags
from openemma.prompts import PromptError, PromptSet

T = TypeVar("T")
Flags = Annotated[T, tyro.conf.arg(name="")]  # a command's dataclass as its own flags: --out, not --args.out
DESCRIPTION = ("Table 1 for any backbone over a nuScenes split (run, the default: openemma-eval --out DIR ...; "
               "its flags: openemma-eval run --help), and the comparison of runs (compare A B ...).")
COMMANDS = tyro.extras.SubcommandApp()
"""openemma-eval's subcommands: one more is one function taking `Flags[ItsArgs]`, under `@COMMANDS.command`."""


@dataclasses.dataclass
class EvalArgs:
    """Plan every eligible keyframe of a split and write results.jsonl, summary.json and summary.md."""
    out: Path = Path("runs/eval")
    """Output folder; running again into it resumes (samples already there are skipped)."""
    wait: bool = False
    """When another run is writing --out: wait for it to end, then resume after it (default: refuse, naming it)."""
    dataroot: Path | None = None
    """nuScenes dataroot; default: the bundled synthetic demo dataset."""
    version: str = "v1.0-mini"
    split: str | None = None
    """An official devkit split: mini_val, mini_train, val (150 scenes), train, test, ..."""
    scenes: tuple[str, ...] = ()
    """Explicit scene names (instead of --split); neither: every scene of the dataroot."""
    backbone: str = "kinematic"
    model: str | None = None
    base_url: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """API backbones: the server's base URL; give it once per server of the same model (one vLLM server per
    node, ...) to spread the samples over them, --concurrency on each."""
    api_key_env: str | None = None
    max_new_tokens: int | None = None
    timeout: float | None = None
    """API backbones: seconds to wait for one request's answer (default 120)."""
    max_retries: int | None = None
    """API backbones: retries of a request that timed out or got HTTP 429/5xx, with backoff (default 4)."""
    sample_deadline: float | None = None
    """Seconds one sample may take, all stages and retries together (a batch planned at once shares it);
    past it the sample is recorded as an error and the run goes on. It also caps --timeout. Default: none."""
    method: Method = "openemma"
    """openemma (three questions, then 10 pairs), zero-shot (10 pairs alone), lightemma (a 3-call chain, 6 pairs)."""
    prompts: Path | None = None
    """A prompt-set YAML file; default: the built-in set."""
    concurrency: int = 1
    """API backends: requests in flight (and samples planned at once) per server. Local models run one batch at a
    time."""
    batch_size: int | None = None
    """Samples planned together (one generate per stage for a local model; default 8 for transformers and the
    kinematic baseline, 1 for API servers, whose samples spread over --concurrency requests instead)."""
    retries: int = 2
    n_images: int = 1
    """Keyframes sent as images per request (1 = the current one; up to 10 = the last 5 s)."""
    detections: str = "none"
    """Fill {detections} from: none, gt (ground-truth boxes, an upper bound) or detector (YOLO + 3D lifting)."""
    detector_weights: Path | None = None
    """YOLO weights for --detections detector (default: the synthetic demo weights in openemma/assets/detector)."""
    n_samples: int = 1
    """Self-consistency: stage-2 answers per sample; the plan is their per-step median."""
    sample_temperature: float = 0.7
    """Sampling temperature of the self-consistency answers."""
    sample_stage1: bool = False
    decoding_temperature: float = 0.0
    """Temperature of the ordinary requests (0 = greedy decoding)."""
    carry_intent: bool = False
    """Feed each keyframe's intent to the next one of its scene ({previous_intent}); scenes run in order."""
    ablate: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """Withhold an input (repeatable): image=blank|noise|other-scene (the camera images replaced by a grey
    frame, seeded noise, or the front camera at a keyframe of another scene), history=none|constant (no past
    speeds and curvatures, or the current one repeated). Part of the run's identity; `compare` sets it against
    the plain run (reliance, docs/evaluation.md). A backbone that reads no image is not re-run for image=."""
    constrain: Constrain = "off"
    """answer: each method's final call must end with "Final answer:" and exactly n_future pairs in bounds (a
    grammar for transformers models, xgrammar; a JSON schema for servers, response_format). Part of the run's
    identity."""
    min_past: int | None = None
    """Keyframes of history a sample needs (default: what the method shows, 10 for openemma, 6 for lightemma)."""
    min_future: int | None = None
    """Keyframes of ground truth a sample needs (default: the method's horizon, 10 or 6)."""
    limit: int | None = None
    """Plan at most this many eligible samples (for a quick look)."""
    progress: bool = True
    conventions: tuple[ConventionName, ...] = DEFAULT_PRINTED
    """Conventions of the printed tables (summary.json and summary.md have every one): stp3, uniad, lightemma,
    openemma-reference."""
    implausible: Literal["score", "exclude"] = "score"
    """Samples with implausible values (negative speed, ...): scored as written like every peer does, or excluded."""
    collision: CollisionGeometry = "polygon"
    """Collision and off-road checks of each plan against the true future boxes (and the map's drivable area):
    polygon (the exact ego footprint with its heading against each box, as SparseDrive's evaluation checks;
    docs/evaluation.md, Definitions) or none. NAVSIM's PDM terms are scored with them (none: neither)."""
    baseline: Literal["kinematic", "none"] = "kinematic"
    """The ego-status baseline's row in the summary (each frame's last history pair held, on the same frames,
    with its PDM terms) and each run's gain over it in L2 and PDMS; none: no baseline."""
    engine: Literal["local", "ray"] = "local"
    """local: this process plans (one model, or --concurrency requests per server); ray: --workers Ray actors, each
    holding its own backbone (docs/backbones.md). The same records and files either way."""
    ray_address: str | None = None
    """--engine ray: the cluster (auto: the one `ray start` made on this machine; host:6379: the head's, from a node
    of the cluster); default: the one `ray start` made here, else a Ray instance started for this run."""
    workers: int = 1
    """--engine ray: actors, each with its own backbone (API backbones: --concurrency requests each)."""
    gpus_per_worker: float | None = None
    """--engine ray: GPUs each actor reserves (default: 1 for a transformers backbone where the cluster has
    GPUs, else 0)."""


class UsageError(ValueError):
    """A command line that names something that does not exist (exit status 2, as for a bad option)."""


def base_urls(args: EvalArgs) -> tuple[str, ...]:
    """The --base-url values (a library caller may give one URL as a plain string)."""
    return (args.base_url,) if isinstance(args.base_url, str) else tuple(args.base_url)


def _backbone_options(args: EvalArgs, base_url: str | None) -> dict:
    opts = dict(model=args.model, base_url=base_url, api_key_env=args.api_key_env,
                max_new_tokens=args.max_new_tokens, timeout_s=args.timeout, max_retries=args.max_retries)
    if BACKBONES[args.backbone].backend == "openai-compatible":  # --concurrency N = N requests in flight
        opts["max_concurrency"] = args.concurrency
        if args.sample_deadline is not None and (args.timeout is None or args.timeout > args.sample_deadline):
            # a request still waiting when its sample is given up holds its place among the N until it ends
            opts["timeout_s"] = args.sample_deadline
    return {k: v for k, v in opts.items() if v is not None}


def say(text: object, file=None) -> None:
    """Print a line that may hold text from files or servers (names, errors), its control characters escaped."""
    print(terminal_text(text), file=file or sys.stdout, flush=True)


def _ray_pool(args: EvalArgs, urls: tuple[str, ...], prompts: PromptSet) -> RayPool:
    """--workers actors on the Ray cluster, each loading the backbone (an API backbone: actor i on the i-th
    --base-url, round robin) with paths made absolute (an actor does not run in this directory)."""
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, not {args.workers}")
    model = args.model
    if model is not None and Path(model).exists():
        model = str(Path(model).resolve())
    specs = []
    for i in range(args.workers):
        url = urls[i % len(urls)] if urls else None
        opts = _backbone_options(args, url)
        if model is not None and model != args.model:
            opts["model"] = model
            if args.backbone in GENERIC:  # named as the local engine names it: after --model as given
                opts["name"] = args.model
        specs.append(WorkerSpec(str(Path(args.dataroot).resolve()) if args.dataroot else None, args.version,
                                args.backbone, opts, prompts, args.method, args.retries, args.collision != "none",
                                str(Path(args.detector_weights).resolve()) if args.detector_weights else None,
                                args.detections == "detector", args.sample_deadline, url))
    backend = BACKBONES[args.backbone].backend
    try:
        return RayPool(specs, args.ray_address, gpus_per_worker=args.gpus_per_worker,
                       wants_gpu=backend == "transformers",
                       per_worker=args.concurrency if backend == "openai-compatible" else 1)
    except RayUnavailable as exc:
        raise UsageError(str(exc)) from None


@COMMANDS.command(name="run", is_default=True, help=EvalArgs.__doc__)
def run(args: Flags[EvalArgs]) -> int:
    if args.backbone not in BACKBONES:
        raise UsageError(f"unknown backbone {args.backbone!r}; choose one of: {', '.join(BACKBONES)}")
    ablations(args)  # a bad --ablate is refused before the folder is taken
    with folder_lock(args.out, args.wait, say):  # a second run on --out would plan and write every sample again
        return evaluate(args)


def ablations(args: EvalArgs) -> dict[str, str]:
    """The --ablate flags as RunSettings fields; UsageError (exit 2) naming what is offered for a bad one."""
    try:
        return parse_ablation_flags((args.ablate,) if isinstance(args.ablate, str) else args.ablate)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def evaluate(args: EvalArgs) -> int:
    """The evaluation of `run`, once it holds the output folder."""
    ablated = ablations(args)
    ds = open_dataset(args.dataroot, args.version)
    prompts = PromptSet.load(args.prompts) if args.prompts else PromptSet.default()
    scenes = select_scenes(ds, args.split, args.scenes)
    spec = METHOD_SPECS[args.method]
    min_past = spec.n_past if args.min_past is None else args.min_past
    min_future = spec.n_future if args.min_future is None else args.min_future
    elig = eligible_samples(ds, scenes, min_past, min_future)
    samples = elig.samples[: args.limit] if args.limit else elig.samples
    urls = base_urls(args)
    api = BACKBONES[args.backbone].backend == "openai-compatible"
    if len(urls) > 1 and not api:
        raise UsageError(f"several --base-url need an OpenAI-compatible backbone, not {args.backbone!r}")
    backbones, ray_pool = [], None
    try:
        if args.engine == "ray":  # the actors load the backbones; the driver only plans the batches and writes
            ray_pool = _ray_pool(args, urls, prompts)
            backbone = ray_pool.describe()
        elif args.workers != 1 or args.ray_address is not None or args.gpus_per_worker is not None:
            raise UsageError("--workers, --ray-address and --gpus-per-worker need --engine ray")
        for url in (urls or (None,)) if ray_pool is None else ():  # one client per server, each with its own --concurrency
            backbones.append(load_backbone(args.backbone, **_backbone_options(args, url)))
        backbone = backbones[0] if backbones else backbone
        if not backbone.uses_images and ablated.pop("image_ablation", "none") != "none":
            # its plans cannot change: `compare` lists it as not affected; only a history ablation is left to run
            say(f"{backbone.name} reads no image: --ablate image=... does not change its plans, so it is not run "
                "(compare reports its image reliance as 0, not affected)"
                + ("" if ablated else "; nothing to plan"))
            if not ablated:
                return 0
        run_settings = RunSettings(args.n_images, args.detections, args.n_samples, args.sample_temperature,
                                   args.sample_stage1, args.carry_intent, args.decoding_temperature, **ablated,
                                   constrain=args.constrain)
        planners = [Planner(b, prompts, args.method, retries=args.retries, **run_settings.planner_options())
                    for b in backbones]
        settings = run_settings.identity()
        detect = load_detect(args.detector_weights) if args.detections == "detector" and not ray_pool else None
        results, errors = ResultsFile(args.out / RESULTS), ErrorsFile(args.out / ERRORS)
        experiment = Experiment.of(backbone.name, args.method, prompts.hash, settings)
        say(f"{len(scenes)} scene{'s' * (len(scenes) != 1)}, {elig.n_keyframes} keyframe{'s' * (elig.n_keyframes != 1)}, "
            f"{len(elig.samples)} eligible "
            f"(>= {min_past} past and >= {min_future} future keyframes), planning {len(samples)} "
            f"with {backbone.name} / {args.method} / prompts {prompts.hash}"
            + (f" on {len(urls)} servers" if len(urls) > 1 else "")
            + (f" by {args.workers} Ray worker{'s' * (args.workers != 1)}" if ray_pool else ""))

        maps = MapLayer(ds) if args.collision != "none" else None  # None: no collision or off-road checks

        def plan_group(group: Group, planner: Planner) -> list[RunRecord]:
            tokens = [token for _, token in group]  # with --carry-intent: one scene in time order
            previous = stored_intent_before(ds, results, experiment, tokens[0]) if args.carry_intent else None
            return [p.record for p in plan_records(ds, planner, tokens, run_settings, maps=maps, detect=detect,
                                                   previous_intent=previous, deadline_s=args.sample_deadline,
                                                   previous_record=stored)]

        def stored(sample_token: str) -> RunRecord | None:  # EC: this run's plan at the keyframe before
            return results.latest(RunKey(sample_token, experiment))

        local = BACKBONES[args.backbone].backend == "transformers"
        group = args.batch_size or (1 if api else 8)
        workers = 1 if local else args.concurrency  # one model, one batch at a time
        stop = threading.Event()  # set by run_samples when it stops early
        if ray_pool is not None:  # each batch whole to one actor; the driver's records of the keyframes before with it
            plan = ray_pool.plan_group(ds, results, experiment, run_settings, maps, samples, stop)
            workers = ray_pool.threads
        elif api and urls:  # each sample whole to one server, --concurrency samples at most on each
            pool = ServerPool(urls, args.concurrency)
            plan, workers = pool.spread(lambda i, g: plan_group(g, planners[i])), pool.concurrency
        else:
            plan = functools.partial(plan_group, planner=planners[0])
        totals = run_samples(samples, plan, results, experiment, workers, group, args.progress,
                             by_scene=args.carry_intent, errors=errors, stop=stop)
        results.close()
        errors.close()
    finally:
        for b in backbones:
            b.close()
        if ray_pool is not None:
            ray_pool.close()
    baseline = baseline_records(results.records, ds, maps) if args.baseline != "none" else None
    rows = write_summary(args.out, results.records, errors.records, args.implausible == "exclude", baseline)
    say(summary_markdown(rows, unresolved_errors(results.records, errors.records), args.conventions))
    say(totals.text())
    for line in totals.errors[:5]:
        say(f"  error: {terminal_text(line, keep_newlines=False)}", file=sys.stderr)
    say(f"wrote {args.out / RESULTS}, {args.out / ERRORS}, {args.out / 'summary.json'}, {args.out / 'summary.md'}"
        + (f", {args.out / BASELINE_JSON}" if baseline is not None else ""))
    return 1 if totals.n_errors else 0


@dataclasses.dataclass
class CompareArgs:
    """Score runs by the same rules, one row each, best first, then pair them frame by frame: better or worse."""
    paths: tyro.conf.Positional[tuple[Path, ...]]
    """Results files or folders; a file holding several experiments gives one run per experiment."""
    select: str | None = None
    """Keep only the experiments whose identity (backbone · method · prompts · settings) contains this."""
    convention: ConventionName = "stp3"
    common: bool = False
    """Score every run only on the frames that every run parsed (LightEMMA's rule for a fair table)."""
    baseline: Literal["kinematic", "none"] = "kinematic"
    """kinematic: the row of each frame's last history pair (speed, curvature) held over the horizon, and each
    run's gain over it in L2 and PDMS (the reference of the frame-by-frame comparisons); none: no baseline."""
    dataroot: Path | None = None
    """The runs' nuScenes dataroot, to score the baseline's PDM terms on it (default: none, they are –)."""
    version: str = "v1.0-mini"
    top: int = 10
    """Most improved and most worsened frames listed per pair of runs."""


@COMMANDS.command(name="compare", help=CompareArgs.__doc__)
def compare_main(args: Flags[CompareArgs]) -> int:
    if not args.paths:
        raise UsageError("compare needs at least one results file or folder")
    runs = load_runs(args.paths, args.select, args.convention)
    baseline = None if args.baseline == "none" else "kinematic"
    ds = open_dataset(args.dataroot, args.version) if args.dataroot is not None and baseline else None
    maps = MapLayer(ds) if ds is not None else None
    say(compare_all(runs, args.common, baseline, ds, maps).markdown(args.top))
    return 0


@dataclasses.dataclass
class ImportArgs:
    """Import published runs of another framework as results.jsonl and summary files, to score and browse here."""
    format: tyro.conf.Positional[Literal["lightemma"]]
    """The framework that wrote the run (lightemma: LightEMMA's output/scene-*.json)."""
    path: tyro.conf.Positional[Path]
    """One model's run folder, or a folder of them (one per model)."""
    out: Path = Path("runs/imported")
    """Output folder; importing again adds only frames not there yet."""
    wait: bool = False
    """When another run is writing --out: wait for it to end (default: refuse, naming it)."""
    conventions: tuple[ConventionName, ...] = ("stp3", "uniad", "lightemma")
    """Conventions of the printed tables (summary.json and summary.md have every one)."""
    implausible: Literal["score", "exclude"] = "score"
    """Frames with implausible values (negative speed, ...): scored as written like every peer does, or excluded."""
    baseline: Literal["kinematic", "none"] = "kinematic"
    """The ego-status baseline's row (each frame's last history pair held) and each model's L2 gain over it;
    none: no baseline. No dataset is at hand: its PDM terms are –."""


@COMMANDS.command(name="import", help=ImportArgs.__doc__)
def import_main(args: Flags[ImportArgs]) -> int:
    from openemma.evaluation.lightemma import import_lightemma
    with folder_lock(args.out, args.wait, say):
        imported = import_lightemma(args.path, args.out)
        results = ResultsFile(args.out / RESULTS)
        results.close()
        baseline = baseline_records(results.records) if args.baseline != "none" else None
        rows = write_summary(args.out, results.records, exclude_implausible=args.implausible == "exclude",
                             baseline=baseline)
    say(summary_markdown(rows, conventions=args.conventions))
    for model, n_frames, n_written in imported:
        say(f"{terminal_text(model, keep_newlines=False)}: {n_frames} frames, {n_written} new records "
            f"({n_frames - n_written} already there)")
    say(f"wrote {args.out / RESULTS}, {args.out / 'summary.json'}, {args.out / 'summary.md'}"
        + (f", {args.out / BASELINE_JSON}" if baseline is not None else ""))
    return 0


@COMMANDS.command(name="closed-loop", help=ClosedLoopArgs.__doc__)
def closed_loop_main(args: Flags[ClosedLoopArgs]) -> int:
    return closed_loop(args)


@dataclasses.dataclass
class ReportArgs:
    """Write a static report of results files: a folder that opens from the file system or any static host."""
    paths: tyro.conf.Positional[tuple[Path, ...]]
    """Results files or folders (every experiment in them is a model of the report)."""
    out: Path = Path("report")
    """The report's folder (index.html in it); an earlier report there is replaced."""
    dataroot: Path | None = None
    """The dataset of the runs, for camera images with every run's corridor; without it, plots and text only."""
    version: str = "v1.0-mini"
    select: str | None = None
    """Only the experiments whose label contains this."""
    title: str = "OpenEMMA results"


@COMMANDS.command(name="report", help=ReportArgs.__doc__)
def report_main(args: Flags[ReportArgs]) -> int:
    from openemma.report import build_report
    if not args.paths:
        raise UsageError("report needs at least one results file or folder")
    ds = open_dataset(args.dataroot, args.version) if args.dataroot is not None else None
    stats = build_report(list(args.paths), args.out, ds, args.select, args.title)
    say(f"wrote {stats.out / 'index.html'}: {stats.n_frames} frames of {stats.n_runs} model"
        f"{'s' * (stats.n_runs != 1)}, {stats.n_images} camera images, {stats.n_bytes / 1e6:.1f} MB, "
        f"in {stats.seconds:.1f} s")
    return 0


def main(argv: list[str] | None = None) -> None:
    configure_logging("openemma-eval", verbose=bool(os.environ.get("OPENEMMA_VERBOSE")))
    try:  # no subcommand named: run (so today's `openemma-eval --out ...` lines keep working)
        code = COMMANDS.cli(prog="openemma-eval", args=argv, description=DESCRIPTION)
    except UsageError as exc:
        say(f"openemma-eval: {exc}", file=sys.stderr)
        sys.exit(2)
    except (DatasetError, BackboneError, PromptError, FileNotFoundError, ValueError, FolderBusy, WriteFailed) as exc:
        sys.exit(terminal_text(f"openemma-eval: {exc}"))
    sys.exit(code)


if __name__ == "__main__":
    main()
