"""`openemma-eval --engine ray`: the samples planned by N Ray actors, each holding one planner with its own
backbone (a transformers model on its own GPU, or a client of an API server), the results written by the driver.

The driver runs the local engine's loop (`runner.run_samples`: resume, batches, one progress bar, errors.jsonl,
the consecutive-error stop) with a `runner.ServerPool` over the actors: a batch goes whole to a free actor, and a
batch whose actor died (Ray restarts it, `max_restarts`) is planned again on another. Only the driver writes, so
a batch is written once, after its actor returned it.

Records equal the local engine's (timings aside; none names its actor). Each actor makes the same
`plan_records` call; what only the driver knows travels with the batch: the intent stored before a carried
chain, and for EC the records of the keyframes before the batch. A batch whose keyframe before is still being
planned by another actor (the local engine plans batches one after the other, so it always has that record)
comes back without that EC; the driver then scores that record's PDM terms again with the record once it has
it (`pdm_columns.record_pdm`, the step `plan_records` uses), and without it where that batch failed, as the
local engine would.

    specs = [WorkerSpec(dataroot, "v1.0-trainval", "qwen2-vl-7b", {}, prompts)] * 4   # one per actor
    with RayPool(specs, address="auto", gpus_per_worker=1) as pool:   # ray.init unless already connected
        backbone = pool.describe()                                      # name, uses_images: the run's identity
        stop = threading.Event()
        plan = pool.plan_group(ds, results, experiment, settings, maps, samples, stop)
        totals = run_samples(samples, plan, results, experiment, pool.threads, 8, stop=stop)
"""
from __future__ import annotations

import logging
import os
import threading
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from openemma.backbones import BackboneError, Cancelled
from openemma.evaluation.pdm_columns import keyframe_before, record_pdm
from openemma.evaluation.records import Experiment, RunKey, RunRecord
from openemma.evaluation.results_file import ResultsFile
from openemma.evaluation.runner import DEADLINE_POLL_S, Group, ServerPool

log = logging.getLogger(__name__)

INSTALL = "pip install 'openemma-inspector[ray]'"
ACTOR_PREFIX = "openemma-eval"  # actors are named "<prefix>-<run id>-<index>" (ray.util.list_named_actors)


class RayUnavailable(RuntimeError):
    """Ray is not installed, or no Ray cluster answers at the address given."""


class WorkerLost(BackboneError):
    """The actor planning a batch died (its process killed, its node gone): the pool plans the batch on another."""


def import_ray():
    """The `ray` module, or RayUnavailable naming the extra that installs it."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"--engine ray needs Ray: {INSTALL} ({exc})") from None
    return ray


@dataclass(frozen=True)
class WorkerSpec:
    """What one actor loads: the dataset, one backbone, the prompts and method (everything but the run's
    settings, which come with each batch). Paths are absolute: an actor's working directory is not the driver's."""
    dataroot: str | None
    version: str
    backbone: str
    backbone_options: dict
    prompts: Any  # the PromptSet the driver loaded (its hash is in the run's identity)
    method: str = "openemma"
    retries: int = 2
    maps: bool = True  # collision, off-road and PDM checks against the map (MapLayer)
    detector_weights: str | None = None
    detect: bool = False  # --detections detector: YOLO + lifting in the actor
    deadline_s: float | None = None
    server: str | None = None  # the --base-url this actor's backbone talks to (records name it, as locally)


class BackboneIdentity(NamedTuple):
    """What the driver knows of the actors' backbone (it loads none itself)."""
    name: str
    uses_images: bool


class PlanWorker:
    """One actor's state: the dataset, the backbone, and a planner per run settings. A plain class (Ray wraps
    it in `RayPool`), so that it also runs, and is tested, in one process."""

    def __init__(self, spec: WorkerSpec):
        from openemma.backbones import load_backbone
        from openemma.data import open_dataset
        from openemma.data.maps import MapLayer
        from openemma.evaluation.plan_records import load_detect
        self.spec = spec
        self.ds = open_dataset(Path(spec.dataroot) if spec.dataroot else None, spec.version)
        self.backbone = load_backbone(spec.backbone, **spec.backbone_options)
        self.maps = MapLayer(self.ds) if spec.maps else None
        self.detect = load_detect(Path(spec.detector_weights) if spec.detector_weights else None) if spec.detect \
            else None
        self._planners: dict = {}
        self._lock = threading.Lock()  # an API actor plans several batches at once (max_concurrency)

    def describe(self) -> tuple[str, bool]:
        """(backbone name, whether it reads images): what the driver needs for the run's identity."""
        return self.backbone.name, bool(self.backbone.uses_images)

    def _planner(self, settings):
        from openemma.planner import Planner
        with self._lock:
            if settings not in self._planners:
                self._planners[settings] = Planner(self.backbone, self.spec.prompts,
                                                   self.spec.method, retries=self.spec.retries,
                                                   **settings.planner_options())
            return self._planners[settings]

    def plan(self, tokens: Sequence[str], settings, previous_intent: str | None,
             known: dict[str, RunRecord | None]) -> list[RunRecord]:
        """The batch's records: `plan_records` as the local engine calls it; `known` holds the driver's records
        of the keyframes before (EC), None where it has none (yet)."""
        from openemma.evaluation.plan_records import plan_records
        records = [p.record for p in plan_records(self.ds, self._planner(settings), list(tokens), settings,
                                                  maps=self.maps, detect=self.detect, previous_intent=previous_intent,
                                                  deadline_s=self.spec.deadline_s, previous_record=known.get)]
        if self.spec.server is not None:
            for record in records:
                record.extra["server"] = self.spec.server
        return records

    def close(self) -> None:
        self.backbone.close()


class RayPool:
    """N PlanWorker actors on a Ray cluster (`address`: "auto", "ray://host:10001", host:port; None: the
    instance this process is connected to, else a new local one), closed with the pool."""

    def __init__(self, specs: Sequence[WorkerSpec], address: str | None = None, cpus_per_worker: float = 1.0,
                 gpus_per_worker: float | None = None, wants_gpu: bool = False, per_worker: int = 1,
                 max_restarts: int = 3):
        ray = self.ray = import_ray()
        self._started = False
        if not ray.is_initialized():
            try:
                ray.init(address=address or "auto", log_to_driver=True)  # the cluster given, or `ray start`'s here
            except ConnectionError as exc:
                if address:
                    raise RayUnavailable(f"no Ray cluster at --ray-address {address}: {exc}") from None
                # none here: a new instance, a CPU per worker at least (an actor per CPU would wait forever)
                ray.init(log_to_driver=True, num_cpus=max(os.cpu_count() or 1, int(len(specs) * cpus_per_worker)))
            self._started = True
        have = ray.cluster_resources()
        if gpus_per_worker is None:  # a local model on its own GPU where the cluster has any
            gpus_per_worker = 1.0 if wants_gpu and have.get("GPU", 0) >= 1 else 0.0
        for name, each in (("CPU", cpus_per_worker), ("GPU", gpus_per_worker)):
            if each and have.get(name, 0) < len(specs) * each:
                log.warning("the Ray cluster has %g %ss, %d workers need %g: the others wait until it has them",
                            have.get(name, 0), name, len(specs), len(specs) * each)
        self.per_worker = max(1, int(per_worker))
        run_id = uuid.uuid4().hex[:8]
        self.names = [f"{ACTOR_PREFIX}-{run_id}-{i}" for i in range(len(specs))]
        cls = ray.remote(PlanWorker).options  # each actor: one batch (or per_worker API batches) at a time
        self.actors = [cls(name=name, num_cpus=cpus_per_worker, num_gpus=gpus_per_worker, max_restarts=max_restarts,
                           max_task_retries=0, max_concurrency=self.per_worker).remote(spec)
                       for name, spec in zip(self.names, specs)]
        self.pool = ServerPool(self.names, self.per_worker, label_records=False)

    @property
    def concurrency(self) -> int:
        """Batches in the actors at once."""
        return self.pool.concurrency

    @property
    def threads(self) -> int:
        """The driver's threads for `run_samples`: one per batch in the actors, and as many again for batches
        back from an actor that wait for an earlier batch's record (so that no actor idles meanwhile)."""
        return 2 * self.pool.concurrency

    def call(self, i: int, method: str, *args):
        """actor i's `method(*args)`: its own exception as raised there, WorkerLost where the actor died."""
        ray = self.ray
        try:
            return ray.get(getattr(self.actors[i], method).remote(*args))
        except ray.exceptions.RayTaskError as exc:  # raised in the actor: the same error the local engine records
            cause = exc.cause if isinstance(exc.cause, Exception) else exc
            raise cause from None
        except ray.exceptions.RayActorError as exc:  # ActorDiedError, ActorUnavailableError
            lost = WorkerLost(f"Ray actor {self.names[i]} was lost while planning: "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            log.warning("%s; its batch goes to another worker, and Ray restarts it", lost)
            raise lost from None

    def describe(self) -> BackboneIdentity:
        """The actors' backbone's name and whether it reads images, once every actor has loaded it (an actor
        that cannot load it fails the run here, before any batch; the planning's time starts with all ready)."""
        identities = {BackboneIdentity(*self.call(i, "describe")) for i in range(len(self.actors))}
        if len(identities) != 1:
            raise BackboneError(f"the Ray workers loaded different backbones: {sorted(identities)}")
        return identities.pop()

    def plan_group(self, ds, results: ResultsFile, experiment: Experiment, settings, maps,
                   todo: Sequence[tuple[str, str]], stop: threading.Event) -> Callable[[Group], list[RunRecord]]:
        """`run_samples`' plan_group: each batch on a free actor with what the driver knows (see the module)."""
        return _DriverState(self, ds, results, experiment, settings, maps, todo, stop).plan_group

    def close(self) -> None:
        for actor in getattr(self, "actors", ()):
            self.ray.kill(actor, no_restart=True)
        self.actors = []
        if self._started:
            self.ray.shutdown()

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _DriverState:
    """The records this run has planned so far and which batch each todo sample is in, for the batches after."""

    def __init__(self, pool: RayPool, ds, results: ResultsFile, experiment: Experiment, settings, maps,
                 todo: Sequence[tuple[str, str]], stop: threading.Event):
        self.pool, self.ds, self.results, self.experiment = pool, ds, results, experiment
        self.settings, self.maps, self.stop = settings, maps, stop
        self.ended = {token: threading.Event() for _, token in todo}  # set once its batch is planned or failed
        self.planned: dict[str, RunRecord] = {}  # this run's records by token, before run_samples writes them

    def _record(self, token: str) -> RunRecord | None:
        return self.planned.get(token) or self.results.latest(RunKey(token, self.experiment))

    def plan_group(self, group: Group) -> list[RunRecord]:
        tokens = [token for _, token in group]
        try:
            return self._plan(tokens)
        finally:
            for token in tokens:
                self.ended[token].set()

    def _plan(self, tokens: list[str]) -> list[RunRecord]:
        from openemma.evaluation.plan_records import stored_intent_before
        previous = (stored_intent_before(self.ds, self.results, self.experiment, tokens[0])
                    if self.settings.carry_intent else None)
        known: dict[str, RunRecord | None] = {}
        waiting: dict[int, str] = {}  # index in the batch -> its keyframe before, still being planned elsewhere
        for r, token in enumerate(tokens):
            before = keyframe_before(self.ds, token)
            if before is None or (r > 0 and tokens[r - 1] == before):
                continue  # plan_records takes the batch's own plan
            known[before] = self._record(before)
            if known[before] is None and before in self.ended and not self.ended[before].is_set():
                waiting[r] = before
        plan_on = self.pool.pool.spread(
            lambda i, g: self.pool.call(i, "plan", [t for _, t in g], self.settings, previous, known))
        records = plan_on([("", t) for t in tokens])
        if self.maps is not None:
            for r, before in waiting.items():
                while not self.ended[before].wait(DEADLINE_POLL_S):
                    if self.stop.is_set():
                        raise Cancelled("the run stopped before the keyframe before this batch was planned")
                if (earlier := self._record(before)) is not None:  # as the local engine would have scored it
                    records[r].pdm = record_pdm(self.ds, [tokens[r]], [records[r].pairs], self.maps,
                                                lambda _t: earlier)[0]
        for token, record in zip(tokens, records, strict=True):
            self.planned[token] = record
        return records
