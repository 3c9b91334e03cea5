"""openemma-eval over several servers of one model: samples spread over every --base-url, each whole on one server,
--concurrency on each, and a server that is down hands its samples to the others."""
import json

import numpy as np
import pytest
from PIL import Image

from openemma.cli.eval import EvalArgs, main, run
from openemma.evaluation.results_file import ERRORS, RESULTS

from .browser import free_port
from .chat_server import ChatServer
from .dataroots import write_motion_dataroot
from .plan_frames import road_image

N_SAMPLES = 8


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    r = tmp_path_factory.mktemp("servers_root")
    speeds = np.full(N_SAMPLES + 2, 6.0)
    write_motion_dataroot(r, speeds, np.zeros_like(speeds))
    cam = r / "samples" / "CAM_FRONT"
    cam.mkdir(parents=True)
    for i in range(len(speeds) + 1):
        Image.fromarray(road_image(i, (320, 180))).save(cam / f"{i:03d}.jpg")
    return r


@pytest.fixture
def servers():
    pair = [ChatServer(), ChatServer()]
    yield pair
    for s in pair:
        s.close()


def _lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_samples_spread_over_every_base_url_each_whole_on_one_server(root, tmp_path, servers, monkeypatch):
    for s in servers:
        s.delay_s = 0.02
    out = tmp_path / "two"
    argv = ["--out", str(out), "--dataroot", str(root), "--no-progress", "--backbone", "openai-compatible",
            "--model", "m", "--base-url", servers[0].url, "--base-url", servers[1].url, "--concurrency", "2",
            "--min-past", "0", "--min-future", "0", "--limit", str(N_SAMPLES), "--collision", "none"]
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    records = _lines(out / RESULTS)
    assert len(records) == N_SAMPLES and all(r["status"] == "complete" for r in records)
    by_server = {s.url: [r for r in records if r["server"] == s.url] for s in servers}
    assert all(by_server.values())  # both servers planned samples
    for s in servers:
        # every stage of a sample (3 questions + the trajectory) went to the server that planned it
        assert len(s.requests) == 4 * len(by_server[s.url])
        assert s.max_in_flight <= 2  # --concurrency per server
    assert {r["backbone"] for r in records} == {"m"}  # one experiment, whichever server planned it


def test_a_down_server_hands_its_samples_to_the_others(root, tmp_path, servers):
    up = servers[0]
    down = f"http://127.0.0.1:{free_port()}/v1"
    args = EvalArgs(out=tmp_path / "one_down", dataroot=root, progress=False, backbone="openai-compatible", model="m",
                    base_url=(down, up.url), concurrency=2, min_past=0, min_future=0, limit=N_SAMPLES,
                    collision="none")
    assert run(args) == 0
    records = _lines(tmp_path / "one_down" / RESULTS)
    assert len(records) == N_SAMPLES and {r["server"] for r in records} == {up.url}
    assert _lines(tmp_path / "one_down" / ERRORS) == []
    assert len(up.requests) == 4 * N_SAMPLES


def test_a_sample_every_server_failed_is_an_error_naming_each(root, tmp_path):
    urls = tuple(f"http://127.0.0.1:{free_port()}/v1" for _ in range(2))
    args = EvalArgs(out=tmp_path / "all_down", dataroot=root, progress=False, backbone="openai-compatible", model="m",
                    base_url=urls, concurrency=1, min_past=0, min_future=0, limit=3, collision="none")
    assert run(args) == 1
    assert _lines(tmp_path / "all_down" / RESULTS) == []
    errors = _lines(tmp_path / "all_down" / ERRORS)
    assert len(errors) == 3
    for e in errors:
        assert e["error"].count("could not connect") == 2 and all(u in e["error"] for u in urls)


def test_several_base_urls_need_an_api_backbone(root, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "k"), "--dataroot", str(root), "--base-url", "http://a/v1",
              "--base-url", "http://b/v1"])
    assert exit_.value.code == 2
    assert "several --base-url need an OpenAI-compatible backbone" in capsys.readouterr().err
