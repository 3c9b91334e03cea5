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


# of every model: two scenes and one with an answer that does not parse (the shared runs have 19 such of 3908)
LIGHTEMMA_SAMPLE_SCENES = ("scene-0077.json", "scene-0078.json", "scene-0083.json")


@pytest.fixture(scope="session")
def lightemma_sample(lightemma_runs, tmp_path_factory) -> LightEMMAImported:
    """Three scene files of every model of the shared runs (about 80 frames each), copied into a folder of the
    same layout and imported once per test run (a second or less): for tests of wiring on real answers that
    need not read all 3 x 3908 frames (that import is `lightemma_imported`, in the slow tier)."""
    import shutil

    from openemma.evaluation.lightemma import import_lightemma, run_folders
    from openemma.evaluation.results_file import RESULTS, read_records
    runs = tmp_path_factory.mktemp("lightemma-sample-runs")
    folders = run_folders(lightemma_runs)
    for folder in folders:
        (runs / folder.name / "output").mkdir(parents=True)
        for name in LIGHTEMMA_SAMPLE_SCENES:
            if not (folder / "output" / name).is_file():
                pytest.skip(f"{folder / 'output' / name} not found: the sample needs the published runs")
            shutil.copyfile(folder / "output" / name, runs / folder.name / "output" / name)
    out = tmp_path_factory.mktemp("lightemma-sample-imported")
    imported = import_lightemma(runs, out)
    records, n_bad = read_records(out / RESULTS)
    return LightEMMAImported(dict(zip((f.name for f in folders), imported)), out, records, n_bad)


# Tiers, marked from the fixtures a test uses (`pytest -m "not browser and not models and not slow"` is the
# fast tier): Chromium driving a page, the tiny random-weight models, the generated demo dataset, and `slow`:
# what takes seconds whatever the test does: a real process boundary (a Ray cluster, a wheel in a fresh venv,
# a process killed or raced, each example run as a user runs it: a fresh interpreter importing the devkit
# costs 2-4 s), a demo build, or the full import of the shared LightEMMA runs (3 x 3908 frames, about 18 s). Tests that run or train the
# detector carry `@pytest.mark.models` themselves (no fixture names them). OMP_NUM_THREADS=1 above already
# keeps torch to one thread wherever a test imports it.
TIER_OF_FIXTURE = {"browser": "browser", "chromium": "browser", "tiny_vlm_root": "models", "demo_root": "demo",
                   "ray_cluster": "slow", "lightemma_imported": "slow", "run_example": "slow"}
# slow tests that no fixture names, by node id (file::test), each for the process boundary it crosses
SLOW_TESTS = {
    # builds the sdist and the wheel, installs it into a fresh venv and starts the inspector from it
    "tests/test_packaging.py::test_wheel_installed_in_a_fresh_venv_opens_the_demo_inspector_with_its_assets",
    # an openemma-eval process killed with SIGKILL mid-run, then resumed
    "tests/test_evaluate.py::test_killed_run_resumes_with_every_sample_exactly_once",
    # openemma-eval twice in a private mount namespace (unshare) on a real full tmpfs
    "tests/test_eval_safety.py::test_a_real_full_tmpfs_stops_in_one_line_and_the_resume_completes",
    # a second openemma-eval refused while another process writes the folder
    "tests/test_eval_safety.py::test_a_second_run_on_the_same_out_is_refused_naming_the_first_and_nothing_is_done_twice",
    # two processes racing to repair the demo cache, one rebuilding a demo scene
    "tests/test_synthetic.py::test_a_damaged_cache_is_rebuilt_once_with_the_same_bytes",
    # a real build of one demo scene each (about 6 s), its stderr a pseudo-terminal or a file
    "tests/test_demo_progress.py::test_a_terminal_sees_the_build_progress",
    "tests/test_demo_progress.py::test_a_log_file_gets_the_two_lines_and_no_bar",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        for fixture in set(getattr(item, "fixturenames", ())) & TIER_OF_FIXTURE.keys():
            item.add_marker(TIER_OF_FIXTURE[fixture])
        if item.nodeid.split("[")[0] in SLOW_TESTS:
            item.add_marker("slow")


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




def pytest_unconfigure(config):
    """A run whose process outlives its last test by a minute prints every thread's stack (stderr): what holds
    the exit (a worker that concurrent.futures joins at exit, blocked on a server, waits out its timeout)."""
    import faulthandler
    faulthandler.dump_traceback_later(60, exit=False)
