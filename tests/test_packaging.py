"""The wheel is the product: built with `python -m build`, installed (not editable) into a fresh venv,
it opens the demo inspector with the ego car and the demo detector, so its assets must be package data.

The build runs on a copy of the checkout's files (what git would commit), not in the checkout: a stale
`*.egg-info/SOURCES.txt` there would smuggle files into the sdist that pyproject.toml does not declare.
The fresh venv reaches this venv's dependencies through a `.pth` line instead of reinstalling torch;
that line only extends sys.path, so this venv's editable hook for the checkout is not loaded there.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Run by the fresh venv's python: the installed app's own paths and what it found, as one JSON line
# after RESULT (viser prints lines of its own).
PROBE = r"""
import json, sys
from pathlib import Path
import openemma, inspector
from inspector.app import InspectorArgs, serve
from inspector.layers import EGO_CAR_MESH, SceneLayers

server, app = serve(InspectorArgs(port=0, cache_dir=Path(sys.argv[1])))
layers = SceneLayers(server.scene)  # what every browser session builds: loads the ego-car mesh
frame = app.dataset.frame(app.dataset.sample_tokens(app.scenes[0].name)[0])
_, quality = app.detect(frame)  # loads the demo weights and runs them
print("RESULT", json.dumps({
    "openemma": openemma.__file__, "inspector": inspector.__file__,
    "ego_mesh": str(EGO_CAR_MESH), "ego_glb_bytes": len(layers.ego.glb_data),
    "detector_available": app.detector.available, "detector_weights": str(app.detector.weights),
    "detector_note": app.detector_note, "quality_keys": sorted(quality)}))
server.stop()
"""


def copy_checkout(dest: Path) -> Path:
    """The checkout's tracked and untracked-but-not-ignored files, copied to `dest`."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                            capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listed):
        src = REPO / rel
        if src.is_file():  # a tracked file deleted in the working tree is not part of it
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


def build_wheel(src: Path, out: Path) -> Path:
    """`python -m build` (sdist, then the wheel from the sdist) with this venv's setuptools: no download."""
    done = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(src)],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
    (wheel,) = out.glob("*.whl")
    return wheel


def fresh_venv(root: Path, wheel: Path) -> Path:
    """A venv holding only `wheel`, its dependencies taken from this venv; returns its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    python = root / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
                    "--no-compile", "-q", str(wheel)], check=True)
    # after the install, so that pip does not see this venv's editable install of the same project
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    Path(site, "zz_openemma_test_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    return python


def test_wheel_installed_in_a_fresh_venv_opens_the_demo_inspector_with_its_assets(tmp_path, demo_root):
    wheel = build_wheel(copy_checkout(tmp_path / "src"), tmp_path / "dist")
    venv = tmp_path / "venv"
    python = fresh_venv(venv, wheel)
    (tmp_path / "probe.py").write_text(PROBE)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(OPENEMMA_CACHE=str(demo_root.parent), OMP_NUM_THREADS="1")
    run = subprocess.run([str(python), str(tmp_path / "probe.py"), str(tmp_path / "cache")], cwd=tmp_path,
                         env=env, capture_output=True, text=True, timeout=180, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    (line,) = [x for x in run.stdout.splitlines() if x.startswith("RESULT ")]
    found = json.loads(line.removeprefix("RESULT "))
    assert found["detector_available"], "no demo detector weights in the installed package"
    for key in ("openemma", "inspector", "ego_mesh", "detector_weights"):  # the installed copy, not the checkout
        assert Path(found[key]).resolve().is_relative_to(venv.resolve()), (key, found[key])
    assert found["ego_glb_bytes"] > 0 and "demo weights" in found["detector_note"]
    assert found["quality_keys"], "the demo detector did not run"


def test_every_test_the_slow_tier_names_exists():
    """conftest marks slow tests by node id: a renamed test would silently join the fast tier."""
    from tests.conftest import SLOW_TESTS
    for node in SLOW_TESTS:
        path, name = node.split("::")
        assert f"\ndef {name}(" in (REPO / path).read_text(), node
