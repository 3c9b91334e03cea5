"""Where the project keeps what it builds or remembers: the demo dataset, inspector runs, prompts.

The root is the demo dataset's (`cache_root`: $OPENEMMA_CACHE, else $XDG_CACHE_HOME/openemma,
else ~/.cache/openemma); `data` defines it because `data` depends on nothing else of ours.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from .data.synthetic.cache import cache_root

__all__ = ["cache_root", "dataset_id", "inspector_runs_path"]


def dataset_id(dataroot, version: str) -> str:
    """A short, stable name for a dataroot and version, so that stored runs of datasets stay apart."""
    return hashlib.sha1(f"{Path(dataroot).resolve()}|{version}".encode()).hexdigest()[:10]


def inspector_runs_path(dataroot, version: str, root: Path | None = None) -> Path:
    """The JSONL file where the inspector appends its runs on this dataset (read by the recorder)."""
    return (root or cache_root()) / "inspector" / f"runs-{dataset_id(dataroot, version)}.jsonl"
