"""openemma-eval --engine ray on a local two-CPU Ray instance (one per module: it takes seconds to start):
the records equal the local engine's, a killed actor loses and duplicates nothing, a killed driver resumes."""
import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from openemma.cli.eval import EvalArgs, main, run
from openemma.evaluation.ray_engine import ACTOR_PREFIX, INSTALL
from openemma.evaluation.results_file import ERRORS, RESULTS

from .browser import wait_until
from .plan_frames import SPEEDS, write_planning_dataroot
from .results_lines import first_difference, untimed
from .tiny_vlms import build_tiny_vlm

N_SAMPLES = len(SPEEDS) + 1  # keyframes of the planning scene, all planned with min_past = min_future = 0
LIMIT = 8  # samples of the API runs (4 requests each, the server answering after a delay)


@pytest.fixture(scope="module")
def ray_cluster():
    """A Ray instance of two CPUs for this module; the engine finds it connected and leaves it running."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_planning_dataroot(tmp_path_factory.mktemp("rayroot"))


def lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def by_token(out) -> dict[str, dict]:
    records = lines(out / RESULTS)
    assert len({r["sample_token"] for r in records}) == len(records)  # none written twice
    return {r["sample_token"]: untimed(r) for r in records}


def assert_agree(on_ray: dict, local: dict) -> None:
    assert (where := first_difference(on_ray, local)) is None, where


def test_kinematic_records_equal_the_local_engines(ray_cluster, root, tmp_path):
    kw = dict(dataroot=root, progress=False, min_past=0, min_future=0, batch_size=3)
    assert run(EvalArgs(out=tmp_path / "local", **kw)) == 0
    assert run(EvalArgs(out=tmp_path / "ray", engine="ray", workers=2, **kw)) == 0
    local, on_ray = by_token(tmp_path / "local"), by_token(tmp_path / "ray")
    assert len(local) == N_SAMPLES
    assert_agree(on_ray, local)  # EC of each batch's first keyframe too (planned at the same time, on the other actor)
    assert (tmp_path / "ray" / ERRORS).read_text() == ""
    assert run(EvalArgs(out=tmp_path / "ray", **kw)) == 0  # the local engine finds every sample done
    assert len(lines(tmp_path / "ray" / RESULTS)) == N_SAMPLES
    wait_until(lambda: not any(n.startswith(ACTOR_PREFIX) for n in ray_cluster.util.list_named_actors()),
               timeout_s=30, what="the run's actors gone with it")


def test_tiny_model_records_equal_the_local_engines(ray_cluster, root, tmp_path, tiny_vlm_root):
    kw = dict(dataroot=root, progress=False, backbone="transformers", max_new_tokens=6, batch_size=2, limit=4,
              min_past=0, min_future=0,
              retries=0, model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)))
    assert run(EvalArgs(out=tmp_path / "local", **kw)) == 0
    assert run(EvalArgs(out=tmp_path / "ray", engine="ray", workers=2, gpus_per_worker=0, **kw)) == 0
    local, on_ray = by_token(tmp_path / "local"), by_token(tmp_path / "ray")
    assert len(local) == 4
    assert_agree(on_ray, local)
    assert all(r["stages"]["trajectory"]["completion_tokens"] > 0 for r in on_ray.values())


def _api_args(root, out, server, **kw) -> EvalArgs:
    return EvalArgs(out=out, dataroot=root, progress=False, backbone="openai-compatible", model="test-model",
                    base_url=server.url, min_past=0, min_future=0, **kw)


def test_an_actor_killed_mid_run_loses_and_duplicates_nothing(ray_cluster, root, tmp_path, chat_server):
    chat_server.delay_s = 0.1
    out = tmp_path / "killed-actor"
    killed: list[str] = []

    answer, release = chat_server.reply, threading.Event()

    def held(body) -> str:  # answered only once the actor is killed: both actors are mid-sample until then
        release.wait(60)
        return answer(body)

    def kill_one_planning() -> None:
        wait_until(lambda: (out / RESULTS).exists() and len((out / RESULTS).read_text().splitlines()) >= 2,
                   timeout_s=120, what="a few results lines")
        chat_server.reply = held
        wait_until(lambda: chat_server.in_flight == 2, timeout_s=60, what="both actors waiting for an answer")
        name = next(n for n in ray_cluster.util.list_named_actors() if n.startswith(ACTOR_PREFIX))
        ray_cluster.kill(ray_cluster.get_actor(name), no_restart=False)
        killed.append(name)
        chat_server.reply = answer
        release.set()

    killer = threading.Thread(target=kill_one_planning, daemon=True)
    killer.start()
    assert run(_api_args(root, out, chat_server, engine="ray", workers=2, limit=LIMIT)) == 0
    killer.join(timeout=5)
    assert killed
    tokens = [r["sample_token"] for r in lines(out / RESULTS)]
    assert len(tokens) == len(set(tokens)) == LIMIT
    assert (out / ERRORS).read_text() == ""
    assert len(chat_server.requests) > 4 * LIMIT  # the killed actor's unfinished sample asked again


def test_a_killed_driver_resumes_with_every_sample_exactly_once(ray_cluster, root, tmp_path, chat_server):
    chat_server.delay_s = 0.2
    out = tmp_path / "killed-driver"
    address = ray_cluster.get_runtime_context().gcs_address
    cmd = [sys.executable, "-m", "openemma.cli.eval", "--out", str(out), "--dataroot", str(root), "--no-progress",
           "--backbone", "openai-compatible", "--model", "test-model", "--base-url", chat_server.url,
           "--min-past", "0", "--min-future", "0", "--engine", "ray", "--ray-address", address, "--workers", "2", "--limit", str(LIMIT)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ})
    results = out / RESULTS
    try:
        wait_until(lambda: results.exists() and len(results.read_text().splitlines()) >= 2, timeout_s=120,
                   what="a few results lines from the Ray driver")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    n_before = len(results.read_text().splitlines())
    assert n_before < LIMIT  # really killed mid-run
    chat_server.delay_s = 0.0
    assert run(_api_args(root, out, chat_server, engine="ray", workers=2, limit=LIMIT)) == 0
    tokens = [r["sample_token"] for r in lines(results)]
    assert len(tokens) == len(set(tokens)) == LIMIT


def test_without_ray_the_engine_names_the_extra_and_exits_2(root, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is not installed
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "no-ray"), "--dataroot", str(root), "--engine", "ray", "--workers", "2"])
    assert exit_.value.code == 2
    assert INSTALL in capsys.readouterr().err


def test_workers_without_the_ray_engine_are_refused(root, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "local"), "--dataroot", str(root), "--workers", "2"])
    assert exit_.value.code == 2
    assert "--engine ray" in capsys.readouterr().err
