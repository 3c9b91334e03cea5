"""The one loaded backbone all sessions share, swapped only once a replacement has loaded.

Loading happens outside the lock, so runs keep using the old backbone meanwhile; a failed
load leaves everything as it was. Generation holds `lock`: one model answers one request batch
at a time, which is what a single GPU does anyway. Loading is per server, not per browser tab:
every session hears of a change (`loaded_by` says which tab made it) and checks, before it
generates, that the backbone in use is still the one its user saw.
"""
from __future__ import annotations

import logging
import gc
import sys
import threading
from dataclasses import dataclass
from typing import Callable

import psutil

from openemma.backbones import Backbone, load_backbone

from .messages import describe_load_failure

log = logging.getLogger(__name__)

SECRET_OPTIONS = ("api_key",)  # never accepted from the page; keys come from environment variables


@dataclass(frozen=True)
class LoadedBackbone:
    key: str  # registry key
    options: dict  # as given (no secrets: the key itself stays in the server's environment)
    backbone: Backbone

    @property
    def label(self) -> str:
        return self.backbone.name


class BackboneChanged(RuntimeError):
    """The backbone was swapped (by another browser tab) between pressing Run and generating."""


@dataclass(frozen=True)
class FailedLoad:
    key: str
    message: str  # what went wrong, as sentences for the page


def memory_text() -> str:
    """Resident memory of this process and, when CUDA is in use, GPU memory allocated."""
    rss_gb = psutil.Process().memory_info().rss / 1e9
    text = f"RAM {rss_gb:.2f} GB"
    torch = sys.modules.get("torch")  # never import torch just to report memory
    if torch is not None and torch.cuda.is_available():
        alloc = sum(torch.cuda.memory_allocated(i) for i in range(torch.cuda.device_count())) / 1e9
        text += f" · GPU {alloc:.2f} GB allocated"
    return text


class BackboneManager:
    def __init__(self, key: str = "kinematic", **options):
        self.lock = threading.Lock()
        self._swap_lock = threading.Lock()
        self.loading: str | None = None
        self.loaded_by: int | None = None  # client id of the tab that loaded `current`; None: the command line
        self.last_failure: FailedLoad | None = None  # the latest load that failed, until one succeeds
        self._listeners: list[Callable[[], None]] = []
        self.current = LoadedBackbone(key, dict(options), load_backbone(key, **options))

    def on_change(self, callback: Callable[[], None]) -> None:
        self._listeners.append(callback)

    def remove_listener(self, callback: Callable[[], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    def _notify(self) -> None:
        for cb in list(self._listeners):
            try:
                cb()
            except Exception:  # noqa: BLE001 - a closed session must not stop the others
                log.warning("a tab's backbone listener failed", exc_info=True)

    def load(self, key: str, by: int | None = None, **options) -> LoadedBackbone:
        """Load and swap in a backbone (blocking; call from a worker thread). Raises on failure.

        `by` is the client id of the browser tab asking (None: the command line)."""
        bad = [k for k in options if k in SECRET_OPTIONS]
        if bad:
            raise ValueError(f"pass API keys through an environment variable (api_key_env), not {bad}")
        if not self._swap_lock.acquire(blocking=False):
            raise RuntimeError(f"{self.loading} is loading already; wait for it to finish")
        try:
            self.loading = key
            self._notify()
            try:
                new = LoadedBackbone(key, dict(options), load_backbone(key, **options))
            except Exception as exc:
                self.last_failure = FailedLoad(key, describe_load_failure(exc))
                raise
            with self.lock:  # wait for runs on the old backbone to finish
                old, self.current = self.current, new
                self.loaded_by, self.last_failure = by, None
            old.backbone.close()
            gc.collect()
            return new
        finally:
            self.loading = None
            self._swap_lock.release()
            self._notify()
