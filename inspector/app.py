"""`openemma-inspector`: the viser app over a nuScenes dataroot (the bundled demo by default).

    openemma-inspector                                  # demo dataset, kinematic backbone, 127.0.0.1:8080
    openemma-inspector --dataroot /data/nuscenes --version v1.0-mini
"""
from __future__ import annotations

import dataclasses
import ipaddress
import json
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import tyro
import viser

from openemma.cache import cache_root, inspector_runs_path
from openemma.data import Dataset, DatasetError, open_dataset
from openemma.records import read_jsonl

from .backbone_manager import BackboneManager
from .detections import DetectionService
from .frames import FrameCache
from .runs import RunStore
from .session import Session


@dataclasses.dataclass
class InspectorArgs:
    """Open nuScenes keyframes in the browser, plan them with an MLLM backbone, inspect the reasoning."""
    dataroot: Path | None = None
    """nuScenes dataroot (the folder holding VERSION/, samples/, sweeps/, maps/); default: the demo dataset."""
    version: str = "v1.0-mini"
    host: str = "127.0.0.1"
    """Interface to bind. Anything but loopback exposes the app (and your GPU) to the network."""
    port: int = 8080
    sweeps: int = 1
    """LiDAR sweeps per keyframe (1 = the keyframe sweep; more adds earlier, motion-compensated sweeps)."""
    backbone: str = "kinematic"
    """Backbone to load at start (a key of the registry); a failed load falls back to kinematic."""
    model: str | None = None
    """Hub id or local directory for transformers backbones; served model name for API backbones."""
    base_url: str | None = None
    api_key_env: str | None = None
    """Name of the environment variable holding the API key (the key itself is never shown)."""
    max_new_tokens: int | None = None
    results: Path | None = None
    """An openemma-eval results.jsonl (or its folder) to open: its samples are listed worst L2 first."""
    detector_weights: Path | None = None
    """YOLO weights for the detected-boxes layer; default: the synthetic demo weights in assets/detector."""
    cache_dir: Path | None = None
    """Where runs and saved prompts go (default: $OPENEMMA_CACHE or ~/.cache/openemma)."""


class InspectorApp:
    """Shared by all browser sessions: dataset, frame cache, the loaded backbone and the runs."""

    def __init__(self, server: viser.ViserServer, dataset: Dataset, args: InspectorArgs):
        self.server, self.dataset, self.args = server, dataset, args
        self.scenes = dataset.scenes()
        if not self.scenes:
            raise DatasetError(f"{dataset.dataroot} ({dataset.version}) holds no scenes")
        self.frames = FrameCache(dataset, n_sweeps=args.sweeps)
        self._all_tokens = {t for s in self.scenes for t in dataset.sample_tokens(s.name)}
        self.cache_dir = Path(args.cache_dir) if args.cache_dir else cache_root()
        self.runs = RunStore(inspector_runs_path(dataset.dataroot, dataset.version, self.cache_dir))
        self.backbones = BackboneManager()
        self.detector = DetectionService(args.detector_weights)
        self.detector_note = self.detector.note
        self.detection_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="detect")
        self.opened_results: list[tuple[str, list, int]] = []  # (name, runs, lines not in this dataset)
        if args.results is not None:
            self.opened_results.append(self.open_results(str(args.results)))
        if args.backbone != "kinematic" or args.model:
            self._preload(args)
        self.sessions: dict[int, Session] = {}
        self._lock = threading.Lock()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def open_results(self, path: str) -> tuple[str, list, int]:
        """Load a results file's records as stored runs (not copied into the inspector's own file)."""
        p = Path(path).expanduser()
        if p.is_dir():
            p = p / "results.jsonl"
        if not p.is_file():
            raise FileNotFoundError(f"no results file at {p}")
        return self._add_results(str(p), read_jsonl(p)[0])

    def open_results_text(self, name: str, text: str) -> tuple[str, list, int]:
        records = [json.loads(line) for line in text.splitlines() if line.strip()]
        return self._add_results(name, records)

    def _add_results(self, name: str, records: list[dict]) -> tuple[str, list, int]:
        known = [r for r in records if r.get("sample_token") in self._all_tokens]
        if records and not known:
            raise ValueError(f"{name}: none of its {len(records)} samples is in {self.dataset.dataroot} "
                             f"({self.dataset.version}); open the dataset it was made on (--dataroot/--version)")
        runs = [self.runs.add(r, source=name, persist=False) for r in known]
        return name, runs, len(records) - len(known)

    def detect(self, frame) -> tuple[list, dict]:
        """Detected 3D boxes of a keyframe and their quality, for {detections} ([] without weights)."""
        found = self.detector.get(frame)
        return (found.boxes, found.quality) if found is not None else ([], {})

    def _preload(self, args: InspectorArgs) -> None:
        options = {k: v for k, v in dict(model=args.model, base_url=args.base_url, api_key_env=args.api_key_env,
                                         max_new_tokens=args.max_new_tokens).items() if v is not None}
        try:
            loaded = self.backbones.load(args.backbone, **options)
            print(f"loaded backbone {loaded.label}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the app runs on with the kinematic baseline
            print(f"openemma-inspector: could not load backbone {args.backbone!r}: {exc}\n"
                  f"  continuing with the kinematic baseline; load another one in the Model tab.", file=sys.stderr)

    def _connect(self, client: viser.ClientHandle) -> None:
        session = Session(self, client)
        with self._lock:
            self.sessions[client.client_id] = session

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve(args: InspectorArgs) -> tuple[viser.ViserServer, InspectorApp]:
    """Start the server and app (used by main() and by tests)."""
    if not _is_loopback(args.host):
        warnings.warn(f"binding {args.host}: anyone who can reach this address can use the inspector "
                      "and the loaded model", stacklevel=2)
    dataset = open_dataset(args.dataroot, args.version)
    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    return server, InspectorApp(server, dataset, args)


def main() -> None:
    args = tyro.cli(InspectorArgs)
    try:
        server, _ = serve(args)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        sys.exit(f"openemma-inspector: {exc}")
    print(f"OpenEMMA inspector running at http://{args.host}:{server.get_port()}  (Ctrl+C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()


if __name__ == "__main__":
    main()
