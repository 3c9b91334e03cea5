"""The demo dataset in a user cache directory: built once, reused, rebuilt when damaged.

The folder is `<cache>/demo-<key>`, where the cache is $OPENEMMA_CACHE, else
$XDG_CACHE_HOME/openemma, else ~/.cache/openemma, and the key hashes the seed and the source of
the generator, so a changed generator builds a new folder instead of serving stale data. A build
goes to a temporary folder under a file lock (two processes never build at once; the second
waits and reuses); `manifest.json`, with every file's size and the tables' sha256, is written
last and the folder is renamed into place, so a folder with a manifest is complete. Each call
checks the manifest against the files (sizes, and hashes of the small tables) and rebuilds on
any mismatch: a deleted or truncated file is noticed, not served.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path

from filelock import FileLock

from openemma.demo.build import DEMO_SEED, VERSION, generate
from openemma.paths import cache_root

MANIFEST = "manifest.json"
_FORMAT = 1
_NOT_CONTENT = {"__init__.py", "cache.py", "preview.py"}  # modules that do not shape the bytes


def content_key(seed: int = DEMO_SEED) -> str:
    """Hash of what determines the dataset's bytes: the seed and the generator's source files."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256(f"format {_FORMAT} seed {seed} version {VERSION}".encode())
    for path in sorted(here.glob("*.py")):
        if path.name not in _NOT_CONTENT:
            h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()[:12]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_manifest(root: Path, key: str, seed: int) -> dict:
    """Record every file under `root` (size and sha256); returns the manifest."""
    files = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.name != MANIFEST):
        files[path.relative_to(root).as_posix()] = {"size": path.stat().st_size, "sha256": _sha256(path)}
    manifest = {"format": _FORMAT, "key": key, "seed": seed, "files": files}
    tmp = root / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    os.replace(tmp, root / MANIFEST)
    return manifest


def problems(root: Path, key: str) -> list[str]:
    """What is wrong with a built folder (empty when it is complete and intact)."""
    try:
        manifest = json.loads((root / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        return [f"no readable manifest ({type(exc).__name__})"]
    if manifest.get("format") != _FORMAT or manifest.get("key") != key:
        return ["manifest of another build"]
    out = []
    for rel, rec in manifest["files"].items():
        path = root / rel
        try:
            size = path.stat().st_size
        except OSError:
            out.append(f"missing {rel}")
            continue
        if size != rec["size"]:
            out.append(f"{rel} is {size} bytes, expected {rec['size']}")
        elif rel.endswith(".json") and _sha256(path) != rec["sha256"]:
            out.append(f"{rel} was modified")
    return out


@contextlib.contextmanager
def _progress_bar():
    """A keyframe progress bar on a terminal's stderr (none when stderr is a file or pipe); yields the
    `progress(done, total)` feed that `generate` calls."""
    from tqdm.auto import tqdm
    # delay: first drawn once the first keyframe has set the total (tqdm draws at once otherwise)
    with tqdm(desc="openemma: demo dataset", unit="keyframe", file=sys.stderr, disable=None, dynamic_ncols=True,
              delay=0.5) as bar:
        def feed(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)
        yield feed


def demo_dataroot(seed: int = DEMO_SEED) -> str:
    """Path of the synthetic demo dataroot (nuScenes v1.0-mini), generated on first use (about 65 s on two busy
    cores, with a progress bar on a terminal)."""
    root = cache_root()
    key = content_key(seed)
    final = root / f"demo-{key}"
    if not problems(final, key):
        return str(final)
    root.mkdir(parents=True, exist_ok=True)  # filelock before 3.13 does not create the lock's folder
    # the OS's lock (flock, msvcrt) through filelock: a builder that dies releases it; no timeout, as a
    # waiting process is better off waiting for the build than starting its own
    with FileLock(root / f"demo-{key}.lock"):
        found = problems(final, key)
        if not found:  # another process built it while we waited
            return str(final)
        why = "" if not final.exists() else f" (the cached copy is damaged: {'; '.join(found[:3])})"
        print(f"openemma: building the synthetic demo dataset in {final}{why}; about 65 s on two busy cores",
              file=sys.stderr)
        for leftover in root.glob(f".demo-{key}.*"):  # from a build that died; we hold the lock
            shutil.rmtree(leftover, ignore_errors=True)
        tmp = root / f".demo-{key}.building-{os.getpid()}"
        start = time.perf_counter()
        with _progress_bar() as bar:
            generate(str(tmp), seed, progress=bar)
        write_manifest(tmp, key, seed)
        if final.exists():
            stale = root / f".demo-{key}.stale-{os.getpid()}"
            os.replace(final, stale)
            shutil.rmtree(stale, ignore_errors=True)
        os.replace(tmp, final)
        print(f"openemma: demo dataset ready in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    return str(final)
