"""What the server lets a page user choose from: API servers, local models and results files.

A page user never types a server path, a URL or the name of an environment variable: those
come from the command line of whoever started the inspector, and the page picks among them by
label. Every choice that comes back from a page is checked against a fresh listing, so a
hand-made websocket message cannot name anything else, and an unknown label gets the same
answer whether or not such a file exists (nothing is revealed about the rest of the disk).
A results folder may hold files of someone else's making: only regular files that resolve inside
it are listed (a link out of it, a FIFO or a device never is).
"""
from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

RESULTS_NAME = "results.jsonl"
MAX_DEPTH = 3  # results.jsonl files are found up to ROOT/a/b/c/results.jsonl
MAX_LISTED = 500


class NotOffered(ValueError):
    """A page asked for something this server does not offer."""


@dataclass(frozen=True)
class ApiServer:
    """An OpenAI-compatible server the page may use; the key's variable stays on the server."""
    name: str
    base_url: str
    api_key_env: str | None = None

    @classmethod
    def parse(cls, spec: str) -> ApiServer:
        """`NAME=URL` or `NAME=URL,ENV_VAR` (the variable holding the key, if the server wants one)."""
        name, sep, rest = spec.partition("=")
        url, _, env = rest.partition(",")
        if not sep or not name.strip() or not url.strip().startswith(("http://", "https://")):
            raise ValueError(f"--api-server {spec!r}: write NAME=http://host:port/v1 or NAME=URL,ENV_VAR")
        return cls(name.strip(), url.strip(), env.strip() or None)

    @property
    def label(self) -> str:
        return f"{self.name} ({self.base_url})"


def _hub_models() -> list[str]:
    """Hub ids with a complete-looking snapshot in the local Hugging Face cache."""
    try:
        from huggingface_hub import scan_cache_dir
        info = scan_cache_dir()
    except Exception:  # noqa: BLE001 - no cache (or an unreadable one) offers nothing
        return []
    return sorted(r.repo_id for r in info.repos if r.repo_type == "model"
                  and any((Path(rev.snapshot_path) / "config.json").is_file() for rev in r.revisions))


def _model_dirs(root: Path) -> list[Path]:
    """Directories with a config.json: the root itself, its children and grandchildren."""
    return [p.parent for pattern in ("config.json", "*/config.json", "*/*/config.json")
            for p in sorted(root.glob(pattern))]


@dataclass
class Offers:
    api_servers: tuple[ApiServer, ...] = ()
    model_roots: tuple[Path, ...] = ()
    results_roots: tuple[Path, ...] = ()
    hub_cache: bool = True  # offer the models of the local Hugging Face cache

    def models(self) -> dict[str, str]:
        """label -> the `model` argument of a transformers backbone (a local dir or a cached hub id)."""
        out = {str(d): str(d) for root in self.model_roots for d in _model_dirs(Path(root).expanduser())}
        if self.hub_cache:
            out.update({hub_id: hub_id for hub_id in _hub_models()})
        return out

    def model(self, label: str) -> str:
        models = self.models()
        if label not in models:
            raise NotOffered(f"{label!r} is not among the models this inspector offers; whoever started it can "
                             "add a folder with --model-dir or download the model to the Hugging Face cache")
        return models[label]

    def api_server(self, label: str) -> ApiServer:
        for s in self.api_servers:
            if label in (s.label, s.name):
                return s
        raise NotOffered(f"{label!r} is not among the API servers of this inspector; whoever started it can "
                         "add one with --api-server NAME=URL")

    def results_files(self) -> dict[str, Path]:
        """label (ROOT-NAME/relative folder) -> results.jsonl (its real path), newest first, under the results
        roots (`files_named`)."""
        return files_named(self.results_roots, RESULTS_NAME)

    def results_file(self, label: str) -> Path:
        files = self.results_files()
        if label not in files:
            raise NotOffered(f"no results file {label!r} in the results folders of this inspector "
                             f"({', '.join(str(r) for r in self.results_roots) or 'none'}); upload it instead, "
                             "or start the inspector with --results-dir")
        return files[label]


def files_named(roots, name: str, skip_dirs: tuple[str, ...] = ()) -> dict[str, Path]:
    """label (ROOT-NAME/relative folder) -> the real path of each file called `name` under `roots`, newest
    first, at most MAX_LISTED, at most MAX_DEPTH folders down: regular files only, whose real path is inside
    their root (a link out of it is not offered), hidden folders and `skip_dirs` not entered."""
    found: list[tuple[float, str, Path]] = []
    for root in roots:
        root = Path(root).expanduser()
        if not root.is_dir():
            continue
        real_root = root.resolve()
        for folder, dirs, files in os.walk(root):
            if len(Path(folder).relative_to(root).parts) >= MAX_DEPTH:
                dirs[:] = []
            dirs[:] = [d for d in dirs if not d.startswith(".") and d not in skip_dirs]
            if name not in files:
                continue
            rel = Path(folder).relative_to(root)
            try:
                real = (Path(folder) / name).resolve()
                info = real.stat()
            except (OSError, RuntimeError):  # RuntimeError: a loop of links
                continue
            if real.is_relative_to(real_root) and stat.S_ISREG(info.st_mode):
                found.append((info.st_mtime, f"{root.name}/{rel}" if rel.parts else root.name, real))
    found.sort(key=lambda t: -t[0])
    return {label: path for _, label, path in found[:MAX_LISTED]}
