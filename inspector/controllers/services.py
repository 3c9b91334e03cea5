"""What a tab's controllers may use besides its model: the server's shared parts and the view's few
outlets (a message, the run status line, a redraw), typed, so that a controller takes no session and a
test can hand it its own."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol


class ServerParts(Protocol):
    """The parts of the inspector's server that every tab shares (InspectorApp has them)."""
    dataset: Any  # openemma.data.Dataset
    frames: Any  # frames.FrameCache: FrameViews, prefetched
    maps: Any  # openemma.data.maps.MapLayer
    backbones: Any  # backbone_manager.BackboneManager: the one loaded backbone
    detector: Any  # detector_service.DetectionService
    detection_pool: Any  # concurrent.futures.Executor shared by the tabs' detections
    runs: Any  # run_store.RunStore: this server's runs

    def detect(self, frame) -> tuple[list, dict]: ...


@dataclass(frozen=True)
class TabServices:
    app: ServerParts
    client_id: int
    notify: Callable[[str, str, bool], None]  # (title, body, error): a toast, kept in the Messages folder
    report_run: Callable[..., None]  # (text, progress=None, error=False): the status line under Run
    redraw: Callable[[], None]  # draw the state again (a worker stored runs the strip shows)
    is_closed: Callable[[], bool]  # the tab's page is gone: workers stop
