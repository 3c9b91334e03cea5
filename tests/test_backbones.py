"""Backbones: the registry, the kinematic default, tiny real transformers models, and an OpenAI-compatible
server on 127.0.0.1 (requests, retries, errors, and a key that never leaks)."""
import base64
import importlib.util
import io
import json
import logging
import os
import shutil
import socket
import sys
import threading
import time
import weakref

import numpy as np
import pytest
from PIL import Image

from openemma.backbones import (BACKBONES, BackboneError, Cancelled, GenerationRequest, list_backbones,
                                load_backbone)
from openemma.parsing import parse_speed_curvature

from .chat_server import error, raw, user_text
from .plan_frames import road_image
from .tiny_vlms import build_tiny_vlm

IMAGE = np.random.default_rng(0).integers(0, 255, (360, 640, 3), dtype=np.uint8)
KEY_ENV = "OPENEMMA_TEST_API_KEY"


# --- registry --------------------------------------------------------------------------------
def test_registry_lists_every_named_backbone_with_what_it_needs():
    keys = [b.key for b in list_backbones()]
    for key in ("kinematic", "qwen2-vl-7b", "qwen2.5-vl-7b", "llava-1.6-mistral-7b", "llama-3.2-11b-vision",
                "gpt-4o", "transformers", "openai-compatible"):
        assert key in keys
    for b in list_backbones():
        assert b.display_name and b.needs and b.backend in ("kinematic", "transformers", "openai-compatible")
    assert BACKBONES["qwen2-vl-7b"].defaults == {"model": "Qwen/Qwen2-VL-7B-Instruct"}
    assert BACKBONES["llava-1.6-mistral-7b"].defaults["model"] == "llava-hf/llava-v1.6-mistral-7b-hf"
    assert BACKBONES["llama-3.2-11b-vision"].defaults["model"] == "meta-llama/Llama-3.2-11B-Vision-Instruct"
    assert 15 <= BACKBONES["qwen2-vl-7b"].gpu_memory_gb <= 24 and BACKBONES["kinematic"].gpu_memory_gb is None
    assert "gated" in BACKBONES["llama-3.2-11b-vision"].needs and "4 bits" in BACKBONES["qwen2-vl-7b"].needs


def test_load_backbone_errors_name_the_choices():
    with pytest.raises(BackboneError, match=r"unknown backbone 'qwen3'; choose one of \['kinematic'"):
        load_backbone("qwen3")
    with pytest.raises(BackboneError, match=r"does not take \['temprature'\]; its options are \['model'"):
        load_backbone("transformers", model="x", temprature=0.1)
    with pytest.raises(BackboneError, match="needs model="):
        load_backbone("transformers")
    with pytest.raises(BackboneError, match="needs base_url="):
        load_backbone("openai-compatible", model="m")


def test_the_default_backbone_needs_no_torch():
    import subprocess
    code = "import sys; from openemma.backbones import load_backbone; b = load_backbone(); print(b.name, 'torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["kinematic", "False"]


# --- kinematic -------------------------------------------------------------------------------
def test_kinematic_continues_the_latest_step_and_says_so():
    bb = load_backbone("kinematic")
    ctx = {"stage": "trajectory", "past_speed_mps": [5.0, 5.5, 6.25], "past_curvature_per_m": [0.0, 0.01, -0.02],
           "n_future": 10, "dt_s": 0.5}
    (g,) = bb.generate([GenerationRequest("plan", context=ctx)])
    r = parse_speed_curvature(g.text)
    assert r.status == "complete" and r.pairs == [(6.25, -0.02)] * 10
    assert "6.25 m/s" in g.text and "turning right" in g.text and "constant" in g.text
    (g,) = bb.generate([GenerationRequest("plan", context={**ctx, "past_speed_mps": [], "past_curvature_per_m": []})])
    assert parse_speed_curvature(g.text).pairs == [(0.0, 0.0)] * 10 and "no motion history" in g.text
    scene, intent = bb.generate([GenerationRequest("describe", context={"stage": "scene_description"}),
                                 GenerationRequest("intent", context={**ctx, "stage": "driving_intent"})])
    assert "no model looks at the image" in scene.text and parse_speed_curvature(scene.text).status == "none"
    assert "6.25 m/s" in intent.text
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        bb.generate([GenerationRequest("plan", context=ctx)], cancel=cancel)


# --- transformers: tiny models of the four families ------------------------------------------
def _tiny(path, n_tokens=6, **options):
    return load_backbone("transformers", model=str(path), max_new_tokens=n_tokens,
                         generate_kwargs={"min_new_tokens": n_tokens}, **options)


def test_tiny_model_batches_with_left_padding_and_counts_tokens(tiny_vlm):
    from transformers import AutoProcessor
    bb = _tiny(tiny_vlm)
    users = ["Describe the traffic lights.", "Which road users matter most, where are they in the image and why?",
             "Go straight or turn?"]
    batch = bb.generate([GenerationRequest(u, images=[IMAGE]) for u in users])
    alone = [bb.generate([GenerationRequest(u, images=[Image.fromarray(IMAGE)])])[0] for u in users]
    assert [g.text for g in batch] == [g.text for g in alone]  # padding does not change a greedy answer
    processor = AutoProcessor.from_pretrained(tiny_vlm)
    for u, g in zip(users, batch):
        conv = [{"role": "user", "content": [{"type": "image", "image": Image.fromarray(IMAGE)},
                                             {"type": "text", "text": u}]}]
        ids = processor.apply_chat_template(conv, add_generation_prompt=True, tokenize=True, return_dict=True,
                                            return_tensors="pt")["input_ids"]
        assert g.prompt_tokens == ids.shape[1]  # the processor's own chat template, image tokens included
        assert g.completion_tokens == 6 and g.finish_reason == "length" and g.seconds > 0
    assert len(set(g.seconds for g in batch)) == 1  # one generate call for the batch
    mixed = bb.generate([GenerationRequest(users[0], images=[IMAGE]),
                         GenerationRequest(users[0], images=[IMAGE], temperature=0.9, max_new_tokens=9)])
    assert mixed[0].text == batch[0].text and mixed[1].completion_tokens == 9
    bb.close()


def test_system_text_reaches_every_template(tiny_vlm):
    bb = _tiny(tiny_vlm, n_tokens=1)
    system = "You plan the motion of a self-driving car from its front camera. " * 4
    plain, with_system = bb.generate([GenerationRequest("Plan.", images=[IMAGE]),
                                      GenerationRequest("Plan.", system=system, images=[IMAGE])])
    # llava-v1.6-mistral's template has no system turn: the text goes into the user turn instead
    assert with_system.prompt_tokens > plain.prompt_tokens + 20
    assert bb._system_role == (tiny_vlm.name != "llava_next")
    bb.close()


def test_cancel_stops_a_long_generation(tiny_vlm_root):
    bb = _tiny(build_tiny_vlm("qwen2_vl", tiny_vlm_root), n_tokens=3000)
    cancel = threading.Event()
    threading.Timer(0.3, cancel.set).start()
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        bb.generate([GenerationRequest("Describe.", images=[IMAGE])] * 3, cancel=cancel)
    assert time.perf_counter() - t0 < 3.0
    with pytest.raises(Cancelled):  # already set: nothing runs
        bb.generate([GenerationRequest("Describe.")], cancel=cancel)


def test_close_releases_the_model(tiny_vlm_root):
    bb = _tiny(build_tiny_vlm("mllama", tiny_vlm_root))
    ref = weakref.ref(bb.model)
    assert "on cpu, float32" in repr(bb)
    bb.close()
    assert ref() is None and "closed" in repr(bb)
    with pytest.raises(BackboneError, match="is closed"):
        bb.generate([GenerationRequest("hi")])


def test_hub_ids_load_from_the_local_cache(tiny_vlm_root, tmp_path):
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "hub" / "models--tiny-org--tiny-qwen2-vl"
    shutil.copytree(build_tiny_vlm("qwen2_vl", tiny_vlm_root), repo / "snapshots" / commit)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    bb = _tiny("tiny-org/tiny-qwen2-vl", cache_dir=str(tmp_path / "hub"))
    assert bb.name == "tiny-org/tiny-qwen2-vl" and bb.generate([GenerationRequest("hi")])[0].completion_tokens == 6


def test_missing_weights_say_how_to_get_them(tmp_path):
    import huggingface_hub
    cli = "hf download" if int(huggingface_hub.__version__.split(".")[0]) >= 1 else "huggingface-cli download"
    t0 = time.perf_counter()
    with pytest.raises(BackboneError) as info:
        load_backbone("qwen2-vl-7b", cache_dir=str(tmp_path))
    assert time.perf_counter() - t0 < 5  # no network retries
    msg = str(info.value)
    assert f"`{cli} Qwen/Qwen2-VL-7B-Instruct" in msg and "--model /path/to/model" in msg
    with pytest.raises(BackboneError, match="gated: accept its license at https://huggingface.co/meta-llama"):
        load_backbone("llama-3.2-11b-vision", cache_dir=str(tmp_path))
    with pytest.raises(BackboneError, match="no model directory at '/nonexistent/model dir'"):
        load_backbone("transformers", model="/nonexistent/model dir")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BackboneError, match="has no config.json"):
        load_backbone("transformers", model=str(tmp_path / "empty"))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    with pytest.raises(BackboneError, match="could not load"):
        load_backbone("transformers", model=str(broken))


def test_memory_estimate_and_a_clear_error_when_it_does_not_fit(tiny_vlm_root):
    from openemma.backbones.memory import count_parameters
    path = build_tiny_vlm("llava_next", tiny_vlm_root)
    bb = _tiny(path)
    assert count_parameters(path) == sum(p.numel() for p in bb.model.parameters()) == bb.n_params
    bb.close()
    with pytest.raises(BackboneError, match=r"does not fit: it needs about 0.0 GB .* float32 .*budget of 1e-05 GB.*"
                                            r"quantization='4bit'"):
        _tiny(path, memory_budget_gb=1e-5)
    _tiny(path, memory_budget_gb=1e-5, check_memory=False).close()


def test_bad_options_and_inputs_are_clear(tiny_vlm_root):
    path = build_tiny_vlm("qwen2_vl", tiny_vlm_root)
    if importlib.util.find_spec("bitsandbytes") is None:
        with pytest.raises(BackboneError, match="needs bitsandbytes: pip install bitsandbytes"):
            _tiny(path, quantization="4bit")
    with pytest.raises(BackboneError, match="quantization must be"):
        _tiny(path, quantization="3bit")
    with pytest.raises(BackboneError, match="dtype must be"):
        _tiny(path, dtype="int4")
    bb = _tiny(path)
    with pytest.raises(BackboneError, match=r"HxWx3 uint8 .* float64 array of shape \(4, 4\)"):
        bb.generate([GenerationRequest("hi", images=[np.zeros((4, 4))])])


# --- OpenAI-compatible ----------------------------------------------------------------------
@pytest.fixture
def api_key(monkeypatch):
    key = "sk-test-" + os.urandom(12).hex()
    monkeypatch.setenv(KEY_ENV, key)
    return key


def _api(server, **options):
    return load_backbone("openai-compatible", model="served-model", base_url=server.url, api_key_env=KEY_ENV,
                         backoff_s=0.01, **options)


def test_requests_carry_model_messages_and_a_jpeg_data_url(chat_server, api_key):
    bb = _api(chat_server, max_new_tokens=77)
    road = road_image(0, (640, 360))
    (g,) = bb.generate([GenerationRequest("Describe the scene.", system="You drive.", images=[road])])
    assert parse_speed_curvature(g.text).status == "complete"
    assert g.prompt_tokens == 11 and g.completion_tokens == len(g.text.split()) and g.finish_reason == "stop"
    (req,) = chat_server.requests
    body = req["body"]
    assert req["path"] == "/v1/chat/completions" and req["headers"]["authorization"] == f"Bearer {api_key}"
    assert body["model"] == "served-model" and body["max_tokens"] == 77 and body["temperature"] == 0.0
    system, user = body["messages"]
    assert system == {"role": "system", "content": "You drive."}
    assert user["role"] == "user" and user["content"][1] == {"type": "text", "text": "Describe the scene."}
    url = user["content"][0]["image_url"]["url"]  # the image before the question (a shared prefix)
    assert url.startswith("data:image/jpeg;base64,")
    decoded = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert decoded.format == "JPEG" and decoded.size == (640, 360)
    assert np.abs(np.asarray(decoded, dtype=float) - road).mean() < 3  # the same picture, JPEG-compressed


def test_a_batch_runs_concurrently_up_to_the_limit(chat_server, api_key):
    chat_server.delay_s = 0.3
    chat_server.reply = lambda body: user_text(body).upper()
    bb = _api(chat_server, max_concurrency=3)
    gens = bb.generate([GenerationRequest(f"q{i}") for i in range(6)])
    assert [g.text for g in gens] == [f"Q{i}" for i in range(6)]  # answers in request order
    assert chat_server.max_in_flight == 3  # three at once, never more


def test_429_and_5xx_are_retried_with_backoff(chat_server, api_key):
    chat_server.script = [error(429, "slow down", {"retry-after": "0.2"}), error(500, "oops"), error(503, "busy")]
    bb = _api(chat_server)
    t0 = time.perf_counter()
    (g,) = bb.generate([GenerationRequest("plan")])
    assert len(chat_server.requests) == 4 and g.text.startswith("Final answer")
    assert time.perf_counter() - t0 >= 0.2  # Retry-After was honoured
    chat_server.script = [error(502, "down")] * 3
    with pytest.raises(BackboneError, match=r"answered HTTP 502 \(3 tries at most\)"):
        _api(chat_server, max_retries=2).generate([GenerationRequest("plan")])
    assert len(chat_server.requests) == 4 + 3  # our retries only: the client itself retries nothing


def test_errors_are_clear_and_never_show_the_key(chat_server, api_key, caplog):
    caplog.set_level(logging.DEBUG)
    bb = _api(chat_server)
    chat_server.script = [error(401, f"Incorrect API key provided: {api_key}")]
    with pytest.raises(BackboneError) as auth:
        bb.generate([GenerationRequest("plan")])
    assert f"refused the API key from ${KEY_ENV}" in str(auth.value)
    chat_server.script = [error(404, "The model `served-model` does not exist")]
    with pytest.raises(BackboneError, match="model 'served-model' not found at http://127.0.0.1"):
        bb.generate([GenerationRequest("plan")])
    chat_server.script = [error(400, "bad image")]
    with pytest.raises(BackboneError, match=r"answered HTTP 400: 'bad image'") as bad:
        bb.generate([GenerationRequest("plan")])
    (g,) = bb.generate([GenerationRequest("plan", images=[IMAGE])])
    shown = [str(auth.value), str(bad.value), repr(bb), str(vars(bb)), json.dumps(g.__dict__), caplog.text]
    assert KEY_ENV in repr(bb)
    assert not any(api_key in s for s in shown)
    assert len(caplog.records) > 0  # the openai/httpx debug logs were captured, and hold no key


@pytest.mark.parametrize("body, content_type", [
    ("<html><body><h1>Welcome to nginx!</h1></body></html>", "text/html"),  # a proxy's page
    ("garbage, not JSON", "application/json"),  # the client library: JSONDecodeError
    ('{"hello": "world"}', "application/json"),  # JSON, but no chat completion
    ("[" + "1, " * 500 + "1]", "application/json"),
])
def test_a_body_that_is_not_a_chat_completion_names_the_server_and_quotes_it(chat_server, api_key, body,
                                                                           content_type):
    chat_server.script = [raw(200, body, content_type)]
    with pytest.raises(BackboneError) as err:
        _api(chat_server).generate([GenerationRequest("plan")])
    quoted = repr(body[:200]) + ("..." if len(body) > 200 else "")
    assert str(err.value) == (f"served-model: {chat_server.url} answered HTTP 200 with a body that is not an "
                              f"OpenAI chat completion: {quoted}")


def test_an_http_error_quotes_what_the_server_said(chat_server, api_key):
    chat_server.script = [raw(400, "prompt is 9000 tokens; this model takes 4096", "text/plain")]
    with pytest.raises(BackboneError, match=r"at http://127.0.0.1:\d+/v1 answered HTTP 400: "
                                            r"'prompt is 9000 tokens; this model takes 4096'$"):
        _api(chat_server).generate([GenerationRequest("plan")])
    page = "<html><body>" + "upstream timed out " * 100 + "</body></html>"
    chat_server.script = [raw(504, page)]
    with pytest.raises(BackboneError) as err:
        _api(chat_server, max_retries=0).generate([GenerationRequest("plan")])
    assert str(err.value).endswith(f"answered HTTP 504 (1 tries at most): {page[:200]!r}...")


@pytest.mark.parametrize("body", [
    {"detail": "Found total 32 <|image_pad|> tokens and 1 images"},  # FastAPI: transformers serve
    {"error": {"message": "Found total 32 <|image_pad|> tokens and 1 images", "type": "BadRequestError"}},  # vLLM
    {"detail": [{"loc": ["body", "messages"], "msg": "Found total 32 <|image_pad|> tokens and 1 images"}]},
])
def test_a_json_error_shows_the_servers_own_message(chat_server, api_key, body):
    chat_server.script = [(400, body, {})]
    with pytest.raises(BackboneError) as err:
        _api(chat_server).generate([GenerationRequest("plan")])
    assert str(err.value).endswith("answered HTTP 400: 'Found total 32 <|image_pad|> tokens and 1 images'")


def test_connection_refused_and_timeouts(chat_server, api_key):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    bb = load_backbone("openai-compatible", model="m", base_url=f"http://127.0.0.1:{port}/v1", api_key_env=KEY_ENV)
    t0 = time.perf_counter()
    with pytest.raises(BackboneError, match=rf"could not connect to http://127.0.0.1:{port}/v1.*Is the server"):
        bb.generate([GenerationRequest("plan")])
    assert time.perf_counter() - t0 < 5
    chat_server.delay_s = 1.0
    with pytest.raises(BackboneError, match=r"did not answer within 0.2 s \(2 tries\)"):
        _api(chat_server, timeout_s=0.2, max_retries=1).generate([GenerationRequest("plan")])


def test_missing_key_and_cancel_during_backoff(chat_server, api_key, monkeypatch):
    monkeypatch.delenv("OPENEMMA_NO_SUCH_KEY", raising=False)
    with pytest.raises(BackboneError, match=r"no API key: set the environment variable OPENEMMA_NO_SUCH_KEY"):
        load_backbone("gpt-4o", api_key_env="OPENEMMA_NO_SUCH_KEY")
    local = load_backbone("openai-compatible", model="m", base_url=chat_server.url, api_key_env="OPENEMMA_NO_SUCH_KEY")
    local.generate([GenerationRequest("plan")])  # a local server started without --api-key
    assert chat_server.requests[-1]["headers"]["authorization"] == "Bearer EMPTY"
    chat_server.script = [error(429, "later", {"retry-after": "20"})]
    cancel = threading.Event()
    threading.Timer(0.3, cancel.set).start()
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        _api(chat_server, max_backoff_s=20).generate([GenerationRequest("plan")], cancel=cancel)
    assert time.perf_counter() - t0 < 3


def test_a_cancelled_call_leaves_no_request_thread_that_would_hold_the_process_at_exit(api_key):
    with socket.socket() as server:  # accepts connections and never answers
        server.bind(("127.0.0.1", 0))
        server.listen()
        url = f"http://127.0.0.1:{server.getsockname()[1]}/v1"
        bb = load_backbone("openai-compatible", model="m", base_url=url, api_key_env=KEY_ENV)
        cancel = threading.Event()
        threading.Timer(0.3, cancel.set).start()
        with pytest.raises(Cancelled):
            bb.generate([GenerationRequest("plan")] * 3, cancel=cancel)
        waiting = [t for t in threading.enumerate() if t.name == f"request {url}" and t.is_alive()]
        assert waiting and all(t.daemon for t in waiting)  # still on the silent server: daemon threads, not joined at exit
