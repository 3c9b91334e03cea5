"""Where the project keeps what it builds or remembers: the demo dataset, inspector runs, prompts.

The root is $OPENEMMA_CACHE, else $XDG_CACHE_HOME/openemma, else ~/.cache/openemma. A leaf
module: everything that writes into the cache asks it, and it imports nothing of ours.
"""
from __future__ import annotations

import hashlib
import os
import re
import threading
from pathlib import Path

CACHE_ENV = "OPENEMMA_CACHE"

__all__ = ["CACHE_ENV", "PLAIN_NAME", "cache_root", "dataset_id", "inspector_runs_path", "plain_file_name",
           "write_bytes_whole", "write_text_new",
           "write_text_whole"]

# A plain file name: no folders, no leading dot, at most 100 characters, so that a name typed in a page,
# read from a dataset or a file can only name a file directly inside the folder it is joined to.
PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 ._-]{0,99}")
_NOT_PLAIN = re.compile(r"[^A-Za-z0-9 ._-]+")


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


def plain_file_name(name: str, suffixes: tuple[str, ...], strict: bool = False) -> str:
    """`name` as a plain file name ending in one of `suffixes` (the first is added when it has none).

    Other characters become `_` (with `strict`, ValueError instead); ValueError when no letter or digit is
    left. The one way this project turns a name it did not choose into a file name."""
    name = str(name).strip()
    if strict and not PLAIN_NAME.fullmatch(name):
        raise ValueError("use a plain file name: letters, digits, spaces, '.', '_' or '-', no folders")
    suffix = next((name[len(name) - len(s):] for s in suffixes if name.lower().endswith(s.lower())), "")
    stem = name[:len(name) - len(suffix)]
    stem = _NOT_PLAIN.sub("_", stem).strip(" ._-")[:100 - len(suffix or suffixes[0])].rstrip(" ._-")
    if not stem:
        raise ValueError("use a name with at least one letter or digit")
    return stem + (suffix or suffixes[0])


def write_bytes_whole(path: Path, data: bytes) -> Path:
    """Write `data` to `path` so that a reader sees the old file or the new one, never a part: a
    temporary file beside it, renamed over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def write_text_new(path: Path, text: str) -> Path:
    """Write `text` to `path` whole, as `write_bytes_whole` does, but only if no file is there:
    FileExistsError otherwise, also when another writer makes one at the same moment."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.new")
    tmp.write_bytes(text.encode("utf-8"))
    try:
        os.link(tmp, path)  # atomic, and never over an existing file
    finally:
        tmp.unlink()
    return path


def write_text_whole(path: Path, text: str) -> Path:
    """`write_bytes_whole` of UTF-8 text."""
    return write_bytes_whole(path, text.encode("utf-8"))
