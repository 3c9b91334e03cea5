"""Where the project keeps what it builds or remembers: the demo dataset, inspector runs, prompts.

The root is $OPENEMMA_CACHE, else $XDG_CACHE_HOME/openemma, else ~/.cache/openemma. A leaf
module: everything that writes into the cache asks it, and it imports nothing of ours.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

CACHE_ENV = "OPENEMMA_CACHE"

__all__ = ["CACHE_ENV", "cache_root", "dataset_id", "inspector_runs_path", "write_bytes_whole", "write_text_whole"]


def cache_root() -> Path:
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "openemma"


def dataset_id(dataroot, version: str) -> str:
    """A short, stable name for a dataroot and version, so that stored runs of datasets stay apart."""
    return hashlib.sha1(f"{Path(dataroot).resolve()}|{version}".encode()).hexdigest()[:10]


def inspector_runs_path(dataroot, version: str, root: Path | None = None) -> Path:
    """The JSONL file where the inspector appends its runs on this dataset (read by the recorder)."""
    return (root or cache_root()) / "inspector" / f"runs-{dataset_id(dataroot, version)}.jsonl"


def write_bytes_whole(path: Path, data: bytes) -> Path:
    """Write `data` to `path` so that a reader sees the old file or the new one, never a part: a
    temporary file beside it, renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def write_text_whole(path: Path, text: str) -> Path:
    """`write_bytes_whole` of UTF-8 text."""
    return write_bytes_whole(path, text.encode("utf-8"))
