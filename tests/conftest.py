"""Shared fixtures: offline settings for every library, and the real nuScenes keyframe when present."""
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("YOLO_OFFLINE", "1")
os.environ.setdefault("YOLO_AUTOINSTALL", "0")
os.environ.setdefault("YOLO_VERBOSE", "0")

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
REAL_SAMPLE = Path(os.environ.get("OPENEMMA_REAL_SAMPLE", REPO.parent / "shared" / "nuscenes-real-sample"))


@pytest.fixture(scope="session")
def real_sample_root() -> Path:
    """The one real nuScenes keyframe of ../shared (set OPENEMMA_REAL_SAMPLE to move it)."""
    if not (REAL_SAMPLE / "v1.0-mini" / "sample.json").is_file():
        pytest.skip(f"real nuScenes sample not found at {REAL_SAMPLE} (set OPENEMMA_REAL_SAMPLE)")
    return REAL_SAMPLE


@pytest.fixture(scope="session", autouse=True)
def _torch_threads():
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory) -> Path:
    """The demo dataset, built once per test session (into a temporary cache unless OPENEMMA_CACHE is set)."""
    from openemma.data import demo_dataroot
    with pytest.MonkeyPatch.context() as mp:
        if not os.environ.get("OPENEMMA_CACHE"):
            mp.setenv("OPENEMMA_CACHE", str(tmp_path_factory.mktemp("cache")))
        return Path(demo_dataroot())
