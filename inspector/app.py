"""`openemma-inspector`: the viser app over a nuScenes dataroot (the bundled demo by default).

    openemma-inspector                                  # demo dataset, kinematic backbone, 127.0.0.1:8080
    openemma-inspector --dataroot /data/nuscenes --version v1.0-mini
    openemma-inspector --api-server vllm=http://127.0.0.1:8000/v1 --model-dir ~/models

What a page user may pick (API servers, model folders, results folders) is set here, on the
command line; bound beyond loopback, the page needs the token printed at start (`access`).
"""
from __future__ import annotations

import logging
import contextlib
import dataclasses
import io
import socket
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import tyro
import viser

from openemma.data import Dataset, DatasetError, open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import read_records, results_path
from openemma.evaluation.terminal import terminal_text
from openemma.logs import configure_logging
from openemma.paths import cache_root, inspector_runs_path

from .access import AccessPolicy, check_token, guarded_viser_server, is_loopback, new_token
from .backbone_manager import BackboneManager
from .detector_service import DetectionService
from .frames import FrameCache
from .saved_layouts import Layout, LayoutError, LayoutFolder
from .notes import NoteStore, notes_path
from .offers import ApiServer, Offers
from .run_store import OpenedResults, RunStore
from .session import Session
from .viser_icons import use_one_archive

log = logging.getLogger(__name__)

DEFAULT_PORT = 8080
MAX_INTERRUPTED = 5  # what closed pages were in the middle of, kept for the next page (the latest)


@dataclasses.dataclass
class InspectorArgs:
    """Open nuScenes keyframes in the browser, plan them with an MLLM backbone, inspect the reasoning."""
    dataroot: Path | None = None
    """nuScenes dataroot (the folder holding VERSION/, samples/, sweeps/, maps/); default: the demo dataset."""
    version: str = "v1.0-mini"
    host: str = "127.0.0.1"
    """Interface to bind. Anything but loopback exposes the app (and your GPU) to the network, behind a token."""
    port: int | None = None
    """Port to serve on. Left out: 8080, or the next free one (said at start); a port given here that another
    program uses is refused, so that a link to it never opens someone else's app."""
    token: str | None = None
    """The access token of the page link, at least 16 characters (default: a random one when one is needed)."""
    require_token: bool = False
    """Ask for the token on loopback too (beyond loopback it is always asked for)."""
    allow_origin: tuple[str, ...] = ()
    """Origins of a reverse proxy in front of the inspector (e.g. https://lab.example.org): their pages may
    open it, and requests may name their host (repeatable). Every other site's page is refused."""
    sweeps: int = 1
    """LiDAR sweeps per keyframe (1 = the keyframe sweep; more adds earlier, motion-compensated sweeps)."""
    backbone: str = "kinematic"
    """Backbone to load at start (a key of the registry); a failed load falls back to kinematic."""
    model: str | None = None
    """Hub id or local directory for transformers backbones; served model name for API backbones."""
    base_url: str | None = None
    """An OpenAI-compatible server to load --model from at start (offered in the page as 'command line')."""
    api_key_env: str | None = None
    """Name of the environment variable holding the API key (the key itself is never shown)."""
    api_server: tuple[str, ...] = ()
    """OpenAI-compatible servers the page may use: NAME=URL or NAME=URL,ENV_VAR_WITH_THE_KEY (repeatable)."""
    model_dir: tuple[Path, ...] = ()
    """Folders whose model directories (with config.json) the page may load; the HF cache is offered too."""
    results_dir: tuple[Path, ...] = ()
    """Folders the page may open results.jsonl files from (default: ./runs and the cache's runs folder)."""
    max_new_tokens: int | None = None
    results: Path | None = None
    """An openemma-eval results.jsonl (or its folder) to open: its samples are listed worst L2 first; runs on
    samples this dataset does not hold (an imported run of another split) open in the Imported runs tab."""
    detector_weights: Path | None = None
    """YOLO weights for the detected-boxes layer; default: the synthetic demo weights in openemma/assets/detector."""
    cache_dir: Path | None = None
    """Where runs and saved prompts go (default: $OPENEMMA_CACHE or ~/.cache/openemma)."""
    layout: str | None = None
    """A layout saved in the page (Scene › Layouts) that every new tab opens on: its scene, keyframe, camera,
    layers and shown and compared variants."""
    verbose: bool = False
    """Print the inspector's info and debug lines (with their logger names) as well as its warnings and errors."""


def without_environment_map(server: viser.ViserServer) -> None:
    """Light the 3D scene with viser's default lights alone, without its image-based environment map.

    The map (viser's built-in HDR image, unless a server sends none) arrives in a page seconds after its first
    frame and makes three.js prefilter it (PMREM) and recompile the lit materials: in Chromium's software
    WebGL (SwiftShader, what a machine without a GPU runs) about 10 s of a core per page, and an idle page's
    once-a-second frame about 40 % dearer. A second tab opened meanwhile, and any click, waited behind it
    (benchmarks/second_tab_bench.py). Lines, points, labels and the map keep their colours; only
    the ego car's mesh looks different (its windows darker)."""
    server.scene.configure_environment_map(None)


class InspectorApp:
    """Shared by all browser sessions: dataset, frame cache, the loaded backbone and the runs."""

    def __init__(self, server: viser.ViserServer, dataset: Dataset, args: InspectorArgs,
                 access: AccessPolicy | None = None, inputs: StartInputs | None = None):
        self.server, self.dataset, self.args = server, dataset, args
        without_environment_map(server)  # before any page connects: each page is sent it first
        inputs = inputs or read_start_inputs(args)
        self.port_note = ""  # said at start when the default port was taken
        self.access = access or AccessPolicy.for_bind(args.host)
        self.scenes = dataset.scenes()
        if not self.scenes:
            raise DatasetError(f"{dataset.dataroot} ({dataset.version}) holds no scenes")
        self.maps = MapLayer(dataset)  # one per dataset: each location's map loads once, on its first keyframe
        self.frames = FrameCache(dataset, n_sweeps=args.sweeps, maps=self.maps)
        self._all_tokens = {t for s in self.scenes for t in dataset.sample_tokens(s.name)}
        self.cache_dir = inputs.cache_dir
        self.offers = inputs.offers
        runs_file = inspector_runs_path(dataset.dataroot, dataset.version, self.cache_dir)
        self.runs = RunStore(runs_file)
        self.notes = NoteStore(notes_path(runs_file))  # every tab's notes and bookmarks, beside the runs
        self.layouts = LayoutFolder(self.cache_dir / "layouts")
        self.start_layout: Layout | None = inputs.layout
        self.backbones = BackboneManager()
        self.detector = DetectionService(args.detector_weights)
        self.detector_note = self.detector.note
        self.detection_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="detect")
        self.imported = RunStore()  # the command line's runs on samples this dataset does not hold
        self.opened_results: list[OpenedResults] = []
        if inputs.results is not None:  # named on the command line: read once, shown to every session
            path, records, skipped = inputs.results
            self.opened_results.append(self.add_results(str(path), records, self.runs, self.imported, skipped))
        if args.backbone != "kinematic" or args.model:
            self._preload(args)
        self.sessions: dict[int, Session] = {}
        self._lock = threading.Lock()
        self._interrupted: list[str] = []  # what closed pages were in the middle of, for the next page
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def add_results(self, name: str, records: list[RunRecord], store: RunStore, imported: RunStore,
                    n_not_records: int = 0) -> OpenedResults:
        """A results file's records as stored runs (never written to the inspector's own file): those on
        samples of this dataset into `store`, the others into `imported`, for the Imported runs tab."""
        if n_not_records and not records:
            raise ValueError(f"{name}: " + ("its one line is not" if n_not_records == 1 else
                                            f"none of its {n_not_records:,} lines is") + " a run record")
        known = [r for r in records if r.sample_token in self._all_tokens]
        others = [r for r in records if r.sample_token not in self._all_tokens]
        return OpenedResults(name, [store.add(r, source=name, persist=False) for r in known],
                             [imported.add(r, source=name, persist=False) for r in others], n_not_records)

    def detect(self, frame) -> tuple[list, dict]:
        """Detected 3D boxes of a keyframe and their quality, for {detections} ([] without weights)."""
        found = self.detector.get(frame)
        return (found.boxes, found.quality) if found is not None else ([], {})

    def _preload(self, args: InspectorArgs) -> None:
        options = {k: v for k, v in {"model": args.model, "base_url": args.base_url, "api_key_env": args.api_key_env,
                                     "max_new_tokens": args.max_new_tokens}.items() if v is not None}
        if args.base_url and not args.api_key_env:
            options["api_key_env"] = None  # a server of one's own gets no key unless --api-key-env names it
        try:
            loaded = self.backbones.load(args.backbone, **options)
            print(f"loaded backbone {loaded.label}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the app runs on with the kinematic baseline
            log.error("could not load backbone %r: %s\n  continuing with the kinematic baseline; load another one "
                      "in the Model tab.", args.backbone, exc)

    def _connect(self, client: viser.ClientHandle) -> None:
        session = Session(self, client)
        with self._lock:
            self.sessions[client.client_id] = session
            told, self._interrupted = self._interrupted, []
        for text in told:  # a reload ends the old page's session: the new page hears what that stopped
            session.notify("Cancelled when its page closed", text, False)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        interrupted = session.close() if session is not None else None
        if interrupted is not None:
            log.info("%s", interrupted)
            with self._lock:
                self._interrupted = [*self._interrupted, interrupted][-MAX_INTERRUPTED:]


@dataclasses.dataclass(frozen=True)
class StartInputs:
    """What the command line names, read and checked before the server starts."""
    cache_dir: Path
    offers: Offers
    layout: Layout | None
    results: tuple[Path, list[RunRecord], int] | None  # the file, its run records, lines that are not one


def read_start_inputs(args: InspectorArgs) -> StartInputs:
    """Every file and folder the command line names, read or checked now, so that a wrong one is a one-line
    error before anything is served (FileNotFoundError, NotADirectoryError or ValueError naming the option)."""
    if args.detector_weights is not None and not Path(args.detector_weights).expanduser().is_file():
        raise FileNotFoundError(f"--detector-weights {args.detector_weights}: no such file")
    for option, folders in (("--model-dir", args.model_dir), ("--results-dir", args.results_dir)):
        for folder in folders:
            if not Path(folder).expanduser().is_dir():
                raise NotADirectoryError(f"{option} {folder}: no such folder")
    cache_dir = Path(args.cache_dir) if args.cache_dir else cache_root()
    offers = offers_of(args, cache_dir)  # ValueError for a malformed --api-server
    try:
        layout = LayoutFolder(cache_dir / "layouts").load(args.layout) if args.layout else None
    except LayoutError as exc:
        raise LayoutError(f"--layout {args.layout!r}: {exc}") from None
    results = None
    if args.results is not None:
        try:
            path = results_path(args.results)
            records, skipped = read_records(path)
        except FileNotFoundError:
            raise FileNotFoundError(f"--results {args.results}: no such file or folder with a results.jsonl") from None
        if skipped and not records:
            raise ValueError(f"--results {path}: " + ("its one line is not" if skipped == 1 else
                                                     f"none of its {skipped:,} lines is") + " a run record")
        results = (path, records, skipped)
    return StartInputs(cache_dir, offers, layout, results)


def offers_of(args: InspectorArgs, cache_dir: Path) -> Offers:
    """What the page may choose from, as the command line sets it."""
    servers = [ApiServer.parse(spec) for spec in args.api_server]
    if args.base_url:
        servers.insert(0, ApiServer("command line", args.base_url, args.api_key_env))
    results = args.results_dir or (Path("runs").resolve(), cache_dir / "runs")
    return Offers(tuple(servers), tuple(Path(d).expanduser() for d in args.model_dir),
                  tuple(Path(d).expanduser() for d in results))


class PortInUse(OSError):
    """The port asked for on the command line is taken."""


def serve(args: InspectorArgs) -> tuple[viser.ViserServer, InspectorApp]:
    """Start the server and app (used by main() and by tests). viser's one socket checks every request
    (`access`): the host it names, a websocket's origin and, beyond loopback or with --require-token,
    the token of the printed link."""
    need_token = args.require_token or not is_loopback(args.host) or args.token is not None
    token = check_token(args.token) if args.token is not None else (new_token() if need_token else None)
    access = AccessPolicy.for_bind(args.host, token, args.allow_origin)
    if not is_loopback(args.host):
        warnings.warn(f"binding {args.host}: whoever has the link with its token can use the inspector "
                      "and the loaded model", stacklevel=2)
    inputs = read_start_inputs(args)
    dataset = open_dataset(args.dataroot, args.version)
    use_one_archive()  # viser's icons: the first tab 2.5 s sooner
    server = guarded_viser_server(access, args.host, DEFAULT_PORT if args.port is None else args.port)
    taken = server.get_port()
    if args.port not in (None, 0, taken):  # viser moves on to the next free port by itself
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
        raise PortInUse(f"port {args.port} on {args.host} is in use (another program or another inspector "
                        "listens there): pick another with --port, or leave --port out to take the next free one")
    app = InspectorApp(server, dataset, args, access, inputs)
    if args.port is None and taken != DEFAULT_PORT:
        app.port_note = f"port {DEFAULT_PORT} is in use, so this inspector serves on port {taken}"
    return server, app


def page_url(app: InspectorApp) -> str:
    """The link to give people: host, port and, when the page needs one, its token."""
    host = app.args.host if app.args.host not in ("0.0.0.0", "::", "") else socket.gethostname()
    host = f"[{host}]" if ":" in host else host
    url = f"http://{host}:{app.server.get_port()}/"
    return f"{url}?token={app.access.token}" if app.access.token is not None else url


def main() -> None:
    args = tyro.cli(InspectorArgs)
    configure_logging("openemma-inspector", args.verbose)
    try:
        server, app = serve(args)
    except (DatasetError, OSError, ValueError) as exc:  # PortInUse is an OSError
        sys.exit(terminal_text(f"openemma-inspector: {exc}"))  # file and folder names escaped
    if app.port_note:
        print(f"openemma-inspector: NOTE {app.port_note}", flush=True)
    print(f"OpenEMMA inspector running at {page_url(app)}  (Ctrl+C to stop)", flush=True)
    if app.access.token is not None:
        print("  the page needs this link with its token: give it only to people who may use the loaded model",
              flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()


if __name__ == "__main__":
    main()
