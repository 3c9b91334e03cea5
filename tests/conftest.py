"""Shared fixtures: offline settings for every library, one cache for the whole test run, and the
real nuScenes keyframe when present."""
import hashlib
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

REPO = Path(__file__).resolve().parents[1]
# Set at import, before anything reads it, so that every test, every subprocess a test starts (they
# inherit the environment) and later runs build the demo dataset once and share it, and none writes
# into the user's ~/.cache/openemma. Keyed by user and checkout: two checkouts never share a folder,
# two runs of one checkout do (the builder locks and checks its manifest, so that is safe).
_RUN_CACHE = Path(tempfile.gettempdir()) / (
    "openemma-tests-" + hashlib.sha1(f"{Path.home()}|{REPO}".encode()).hexdigest()[:10])
os.environ.setdefault("OPENEMMA_CACHE", str(_RUN_CACHE))
os.environ.setdefault("YOLO_CONFIG_DIR", str(Path(os.environ["OPENEMMA_CACHE"]) / "ultralytics"))
os.environ.setdefault("MPLCONFIGDIR", str(Path(os.environ["OPENEMMA_CACHE"]) / "matplotlib"))
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")
os.environ.setdefault("YOLO_VERBOSE", "0")

import pytest  # noqa: E402

# fixtures of the helper modules, registered once: a test names them as arguments, never imports them
pytest_plugins = ["tests.browser", "tests.chat_server", "tests.plan_frames", "tests.tiny_vlms"]

REAL_SAMPLE = Path(os.environ.get("OPENEMMA_REAL_SAMPLE", REPO.parent / "shared" / "nuscenes-real-sample"))
LIGHTEMMA_RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS", REPO.parent / "shared" / "lightemma-runs"))


@pytest.fixture(scope="session")
def real_sample_root() -> Path:
    """The one real nuScenes keyframe of ../shared (set OPENEMMA_REAL_SAMPLE to move it)."""
    if not (REAL_SAMPLE / "v1.0-mini" / "sample.json").is_file():
        pytest.skip(f"real nuScenes sample not found at {REAL_SAMPLE} (set OPENEMMA_REAL_SAMPLE)")
    return REAL_SAMPLE


@pytest.fixture(scope="session")
def lightemma_runs() -> Path:
    """The published LightEMMA runs of ../shared, one folder per model (set OPENEMMA_LIGHTEMMA_RUNS to move them)."""
    if not (LIGHTEMMA_RUNS / "gpt-4o" / "output").is_dir():
        pytest.skip(f"the shared LightEMMA runs are not at {LIGHTEMMA_RUNS} (set OPENEMMA_LIGHTEMMA_RUNS)")
    return LIGHTEMMA_RUNS


class LightEMMAImported(NamedTuple):
    counts: dict[str, tuple[str, int, int]]  # model folder -> (model, frames imported, frames written)
    folder: Path  # where results.jsonl is
    records: list  # read_records of it: every model's RunRecords in file order
    n_bad: int  # its unreadable lines


@pytest.fixture(scope="session")
def lightemma_imported(lightemma_runs, tmp_path_factory) -> LightEMMAImported:
    """Every model of the shared runs imported once per test run (3 x 3908 frames: the slowest step of the
    fast tier when each test imported its own) and read back once; tests read it and never write it."""
    from openemma.evaluation.lightemma import import_lightemma, run_folders
    from openemma.evaluation.results_file import RESULTS, read_records
    out = tmp_path_factory.mktemp("lightemma-imported")
    imported = import_lightemma(lightemma_runs, out)
    records, n_bad = read_records(out / RESULTS)
    return LightEMMAImported(dict(zip((f.name for f in run_folders(lightemma_runs)), imported)), out, records, n_bad)


# Tiers, marked from the fixtures a test uses (`pytest -m "not browser and not models"` is the fast tier):
# Chromium driving a page, the tiny random-weight models, the generated demo dataset. Tests that run or
# train the detector carry `@pytest.mark.models` themselves (no fixture names them). OMP_NUM_THREADS=1
# above already keeps torch to one thread wherever a test imports it.
TIER_OF_FIXTURE = {"browser": "browser", "chromium": "browser", "tiny_vlm_root": "models", "demo_root": "demo"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        for fixture in set(getattr(item, "fixturenames", ())) & TIER_OF_FIXTURE.keys():
            item.add_marker(TIER_OF_FIXTURE[fixture])


@pytest.fixture(scope="session")
def demo_root() -> Path:
    """The demo dataset in the test run's cache (above), built by the first process that asks."""
    from openemma.data import demo_dataroot
    return Path(demo_dataroot())


def pytest_terminal_summary(terminalreporter, config):
    """The order's seed, even under -q (which hides pytest-randomly's header), so a failure that depends
    on order can be rerun with `-p randomly --randomly-seed=N`."""
    seed = getattr(config.option, "randomly_seed", None)
    if seed is not None and config.pluginmanager.hasplugin("randomly"):
        terminalreporter.write_line(f"test order: pytest-randomly seed {seed} (rerun with -p randomly --randomly-seed={seed})")
