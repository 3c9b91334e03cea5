"""`openemma-eval` against a real `transformers serve` (the OpenAI-compatible server that ships with
transformers, with continuous batching), serving a tiny random-weight Qwen2-VL built offline.

The model is made to say its own image token often: its generation_config suppresses every token but
`<|image_pad|>` and four words (a random model says it only now and then). A stage-1 answer with
`<|image_pad|>` that reached the stage-2 prompt made this server refuse the request (HTTP 400, "Found
total 32 <|image_pad|> tokens and 1 images"): the run here must plan every sample with no error, the
answers garbage and recorded as unparsed, and a prompt that does carry the token must come back with the
server's own message.
"""
import importlib.util
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from openemma.backbones import BackboneError, GenerationRequest, load_backbone

from .tiny_vlms import build_tiny_vlm

pytestmark = pytest.mark.skipif(importlib.util.find_spec("fastapi") is None or importlib.util.find_spec("uvicorn") is None,
                                reason="transformers serve needs FastAPI and uvicorn: pip install -e '.[test]' "
                                       "(it installs transformers[serving])")
BIN = Path(sys.executable).parent
IMAGE_TOKEN = "<|image_pad|>"
START_TIMEOUT_S = 180  # a loaded 2-core machine took 20-35 s


def _image_token_model(tiny_vlm_root, out: Path) -> Path:
    """The tiny Qwen2-VL with a generation_config that lets it say only <|image_pad|> and four words."""
    from transformers import AutoTokenizer, GenerationConfig
    path = out / "qwen2_vl_image_token"
    shutil.copytree(build_tiny_vlm("qwen2_vl", tiny_vlm_root), path)
    tok = AutoTokenizer.from_pretrained(path)
    allowed = {*tok.encode(" keep the lane ahead"), tok.convert_tokens_to_ids(IMAGE_TOKEN)}
    config = GenerationConfig.from_pretrained(path)
    config.suppress_tokens = [i for i in range(len(tok)) if i not in allowed]
    config.save_pretrained(path)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tiny_vlm_root, tmp_path_factory):
    """`transformers serve` on 127.0.0.1 with the model preloaded; yields (base_url, model name)."""
    root = tmp_path_factory.mktemp("serve")
    model = _image_token_model(tiny_vlm_root, root)
    port = _free_port()
    log = (root / "serve.log").open("w")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([str(BIN / "transformers"), "serve", str(model), "--host", "127.0.0.1", "--port", str(port),
                             "--device", "cpu", "--continuous-batching"], stdout=log, stderr=subprocess.STDOUT, env=env)
    url = f"http://127.0.0.1:{port}/v1"
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"transformers serve exited with {proc.returncode}:\n{(root / 'serve.log').read_text()}")
            try:
                with urllib.request.urlopen(url + "/models", timeout=2) as r:
                    if str(model) in r.read().decode():
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"transformers serve did not answer in {START_TIMEOUT_S} s:\n"
                            f"{(root / 'serve.log').read_text()}")
            time.sleep(0.5)
        yield url, str(model)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def test_openemma_eval_plans_demo_keyframes_through_the_server(served, demo_root, tmp_path):
    url, model = served
    out = tmp_path / "eval"
    cmd = [str(BIN / "openemma-eval"), "--out", str(out), "--backbone", "openai-compatible", "--model", model,
           "--base-url", url, "--max-new-tokens", "16", "--limit", "2", "--retries", "0", "--concurrency", "4",
           "--no-progress"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "errors 0" in done.stdout, done.stdout
    assert (out / "errors.jsonl").read_text() == ""  # no request failed (the 400 of issue 15 item 19)
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 2
    for rec in records:
        assert rec["status"] == "none" and rec["trajectory_xy"] == []  # garbage, kept as an unparsed sample
        assert rec["stages"]["trajectory"]["completion_tokens"] == 16
        for name in ("scene_description", "critical_objects", "driving_intent"):
            stage = rec["stages"][name]
            assert stage["removed_tokens"].get(IMAGE_TOKEN, 0) > 0 and IMAGE_TOKEN not in stage["output"]
            assert stage["output"] in rec["stages"]["trajectory"]["prompt"]
            assert any(note.startswith(f"stage {name} answer: ") and IMAGE_TOKEN in note for note in rec["notes"])
        assert IMAGE_TOKEN not in rec["stages"]["trajectory"]["prompt"]
    (row,) = [r for r in json.loads((out / "summary.json").read_text()) if r["convention"] == "stp3"]
    assert (row["n_samples"], row["n_unparsed"], row["n_errors"]) == (2, 2, 0)


def test_a_prompt_with_the_image_token_gets_the_servers_own_message(served):
    url, model = served
    bb = load_backbone("openai-compatible", model=model, base_url=url, api_key_env=None, max_new_tokens=4)
    image = np.zeros((56, 56, 3), np.uint8)
    (ok,) = bb.generate([GenerationRequest("Describe the road.", images=[image])])
    assert ok.completion_tokens == 4
    with pytest.raises(BackboneError) as err:
        bb.generate([GenerationRequest(f"Describe the road. {IMAGE_TOKEN}", images=[image])])
    assert f"answered HTTP 400: 'The total number of {IMAGE_TOKEN} tokens" in str(err.value)
