"""Constrained answers (`constrain="answer"`): the answer grammar's bounds, the JSON schema a server gets and
how its answer is read back, the planner constraining the final call only, and tiny random-weight models
(Qwen2-VL, LLaVA-NeXT) that never answer in form unconstrained and always do constrained."""
import ast
import json
import sys

import numpy as np
import pytest

from openemma.backbones import AnswerFormat, BackboneError, GenerationRequest, load_backbone
from openemma.parsing import parse_speed_curvature
from openemma.planner import Planner
from openemma.planner.methods import METHOD_SPECS

from .chat_server import error
from .plan_frames import at_keyframe
from .tiny_vlms import build_tiny_vlm

IMAGE = np.random.default_rng(0).integers(0, 255, (90, 160, 3), dtype=np.uint8)
PROMPTS = ["Plan the next 5 s.", "Final answer: [[5.0, 0.01], ...] is the form.", "A car ahead brakes; what now?"]
MAX_NEW_TOKENS = 220  # room for the longest answer of 10 pairs (196 tokens at one character each) and a little more


def _answer_matcher(fmt: AnswerFormat):
    """A matcher of `fmt`'s answer grammar over a one-character-per-token vocabulary (any text can be fed)."""
    xgr = pytest.importorskip("xgrammar")
    info = xgr.TokenizerInfo([chr(c) for c in range(32, 127)])
    compiled = xgr.GrammarCompiler(info).compile_grammar("root ::= answer\n" + fmt.answer_ebnf())
    return lambda text: (m := xgr.GrammarMatcher(compiled)).accept_string(text) and m.is_completed()


def test_the_answer_grammar_takes_exactly_n_pairs_inside_the_bounds():
    fmt = AnswerFormat(3)
    accepts = _answer_matcher(fmt)
    for pairs in (["0", "0"], ["60", "0.5"], ["60.00", "-0.5000"], ["59.99", "-0.4999"], ["7.5", "0.0123"],
                  ["12", "-0"]):
        text = "Final answer: [" + ", ".join([f"[{pairs[0]}, {pairs[1]}]"] * 3) + "]"
        assert accepts(text), text
        assert parse_speed_curvature(text, n_future=3).pairs == [(float(pairs[0]), float(pairs[1]))] * 3
    ok = "[5, 0.01]"
    for bad in ("[60.01, 0]", "[61, 0]", "[-1, 0]", "[05, 0]", "[5, 0.5001]", "[5, -0.51]", "[5, 1]", "[5.123, 0]",
                "[5, 0.01234]", "[5,0.01]", "(5, 0.01)"):
        assert not accepts(f"Final answer: [{bad}, {ok}, {ok}]"), bad
    assert not accepts(f"Final answer: [{ok}, {ok}]") and not accepts(f"Final answer: [{ok}, {ok}, {ok}, {ok}]")
    assert len(f"Final answer: [{', '.join(['[59.99, -0.4999]'] * 3)}]") == fmt.max_answer_chars()
    tuples = _answer_matcher(AnswerFormat(2, max_speed_mps=9, max_abs_curvature_per_m=0.2, pair_brackets="()"))
    assert tuples("Final answer: [(9.0, 0.2), (8.99, -0.1999)]")
    assert not tuples("Final answer: [(10, 0.1), (1, 0.1)]") and not tuples("Final answer: [(1, 0.21), (1, 0.1)]")
    with pytest.raises(ValueError, match="max_abs_curvature_per_m"):
        AnswerFormat(3, max_abs_curvature_per_m=0.25)


def test_a_json_answer_reads_back_as_the_parsers_text_with_exactly_its_pairs():
    fmt = AnswerFormat(3)
    schema = fmt.response_format()
    assert schema["type"] == "json_schema" and schema["json_schema"]["strict"] is True
    traj = schema["json_schema"]["schema"]["properties"]["trajectory"]
    assert traj["minItems"] == traj["maxItems"] == 3
    assert traj["items"]["properties"]["speed_mps"] == {"type": "number", "minimum": 0, "maximum": 60}
    pairs = [(5.25, 0.0123), (0.0, -0.5), (60.0, 1e-05)]
    content = json.dumps({"reasoning": "Slow for the car ahead.",
                          "trajectory": [{"speed_mps": s, "curvature_per_m": k} for s, k in pairs]})
    text = fmt.text_from_json(content)
    assert text.startswith("Slow for the car ahead.\nFinal answer: [[5.25, 0.0123], ")
    assert parse_speed_curvature(text, n_future=3).pairs == pairs
    assert fmt.text_from_json('{"reasoning": "cut at max_tok') is None
    assert fmt.text_from_json('{"trajectory": [{"speed_mps": 1}]}') is None


def test_without_xgrammar_a_constrained_request_says_what_to_install(monkeypatch):
    from openemma.backbones.constrained import AnswerGrammars
    monkeypatch.setitem(sys.modules, "xgrammar", None)  # as if not installed: importing it raises ImportError
    with pytest.raises(BackboneError, match=r"--constrain answer.*need xgrammar: pip install "
                                            r"'openemma-inspector\[grammar\]'"):
        AnswerGrammars(tokenizer=None, vocab_size=8, stop_token_ids=[1]).get(AnswerFormat(10))


def _server_backbone(server):
    return load_backbone("openai-compatible", model="m", base_url=server.url, api_key_env=None, backoff_s=0.01)


def test_the_server_gets_the_schema_on_the_final_call_only_and_its_pairs_are_the_plan(chat_server, ds):
    pairs = [(6.0 + 0.25 * i, round(0.002 * i, 4)) for i in range(10)]
    answer = json.dumps({"reasoning": "Keep the lane, speed up a little.",
                         "trajectory": [{"speed_mps": s, "curvature_per_m": k} for s, k in pairs]})
    chat_server.reply = lambda body: answer if "response_format" in body else "A straight road, no one near."
    frame, motion = at_keyframe(ds, 12)
    r = Planner(_server_backbone(chat_server), constrain="answer").plan(frame, motion)
    assert r.status == "complete" and r.pairs == pairs and r.retries == 0
    bodies = [q["body"] for q in chat_server.requests]
    assert len(bodies) == 4 and [("response_format" in b) for b in bodies] == [False, False, False, True]
    assert bodies[-1]["response_format"] == AnswerFormat(10).response_format()
    out = r.stages["trajectory"].output
    assert out.startswith("Keep the lane") and ast.literal_eval(out.split("Final answer:")[1].strip()) == \
        [list(p) for p in pairs]
    chat_server.requests.clear()
    Planner(_server_backbone(chat_server), retries=0).plan(frame, motion)  # off: no schema at all
    assert not any("response_format" in q["body"] for q in chat_server.requests)


def test_a_server_that_refuses_the_schema_gets_an_error_naming_the_option(chat_server):
    bb = _server_backbone(chat_server)
    chat_server.script = [error(400, "response_format json_schema is not supported")]
    with pytest.raises(BackboneError, match=r"refused a request with --constrain answer .*HTTP 400: "
                                            r"'response_format json_schema is not supported'.*--constrain off"):
        bb.generate([GenerationRequest("plan", answer_format=AnswerFormat(10))])
    chat_server.script = [error(400, "bad image")]  # the same refusal of a free request says nothing of it
    with pytest.raises(BackboneError, match=r"answered HTTP 400: 'bad image'$"):
        bb.generate([GenerationRequest("plan")])


def test_planner_takes_constrain_and_the_kinematic_backbone_ignores_it(ds):
    with pytest.raises(ValueError, match=r"unknown constrain 'json'; choose one of \('off', 'answer'\)"):
        Planner(load_backbone(), constrain="json")
    frame, motion = at_keyframe(ds, 12)
    planner = Planner(load_backbone(), method="lightemma", constrain="answer")
    assert planner.answer_format == AnswerFormat(6, pair_brackets="()")
    assert planner.plan(frame, motion).status == "complete"


@pytest.mark.parametrize("kind, method", [("qwen2_vl", "zero-shot"), ("llava_next", "lightemma")])
def test_a_tiny_random_model_answers_in_form_on_every_sample_only_when_constrained(kind, method, tiny_vlm_root, ds):
    bb = load_backbone("transformers", model=str(build_tiny_vlm(kind, tiny_vlm_root)), max_new_tokens=MAX_NEW_TOKENS)
    fmt = AnswerFormat(10)
    free = bb.generate([GenerationRequest(p, images=[IMAGE]) for p in PROMPTS])
    assert [parse_speed_curvature(g.text).status for g in free] == ["none"] * len(PROMPTS)
    asked = [GenerationRequest(p, images=[IMAGE], answer_format=fmt) for p in PROMPTS]
    sampled = GenerationRequest(PROMPTS[0], images=[IMAGE], temperature=0.9, answer_format=fmt)
    *constrained, hot = bb.generate([*asked, sampled])
    assert [g.text for g in bb.generate(asked)] == [g.text for g in constrained]  # greedy: the same twice
    for g in [*constrained, hot]:
        parsed = parse_speed_curvature(g.text)
        assert parsed.status == "complete", g.text
        written = ast.literal_eval(g.text.rsplit("Final answer:", 1)[1].strip())
        assert parsed.pairs == [tuple(map(float, p)) for p in written]
        assert not parsed.implausible and g.finish_reason == "stop" and g.completion_tokens <= MAX_NEW_TOKENS
    spec = METHOD_SPECS[method]
    frame, motion = at_keyframe(ds, 12)
    r = Planner(bb, method=method, constrain="answer", retries=0, max_new_tokens=MAX_NEW_TOKENS).plan(frame, motion)
    assert r.status == "complete" and len(r.pairs) == spec.n_future and r.retries == 0
    assert r.stages["trajectory"].output.rsplit("Final answer: [", 1)[1].startswith(spec.answer_brackets[0])
