"""A model's special tokens never travel from one answer into the next prompt (issue 15 item 19).

Stage-1 answers (and the intent carried to the next keyframe) go verbatim into later prompts; a
`<|image_pad|>` among them made a served Qwen2-VL refuse the stage-2 request ("Found total 32
<|image_pad|> tokens and 1 images"), and makes a local processor raise the same way. These tests
check the removal, the note that says so, and that ordinary answer text is left alone.
"""
import pytest

from openemma.backbones import load_backbone
from openemma.backbones.base import COMMON_SPECIAL_TOKENS, remove_special_tokens
from openemma.planner import Planner
from openemma.prompts import STAGE1_KEYS

from .chat_server import user_text
from .plan_frames import at_keyframe
from .tiny_vlms import build_tiny_vlm

KEY_ENV = "OPENEMMA_TEST_API_KEY"
ANSWER = "Final answer: [" + ", ".join("[5.0, 0.01]" for _ in range(10)) + "]"


@pytest.mark.parametrize("text, clean, removed", [
    ("A bus<|image_pad|><|image_pad|> ahead.<|im_end|>", "A bus ahead.", {"<|image_pad|>": 2, "<|im_end|>": 1}),
    ("[INST] Keep the lane. [/INST]</s>", "Keep the lane.", {"[INST]": 1, "[/INST]": 1, "</s>": 1}),
    ("<image>\nA red light.", "\nA red light.", {"<image>": 1}),
    ("<start_of_turn>model\nSlow down.<end_of_turn>", "model\nSlow down.",
     {"<start_of_turn>": 1, "<end_of_turn>": 1}),
    ("<｜begin▁of▁sentence｜>Stop.", "Stop.", {"<｜begin▁of▁sentence｜>": 1}),
    ("[[5.0, 0.01]<|eot_id|>[5.1, 0.0]]", "[[5.0, 0.01] [5.1, 0.0]]", {"<|eot_id|>": 1}),
    ("speed 5<|x|>0", "speed 5 0", {"<|x|>": 1}),  # numbers on either side stay two numbers
])
def test_common_markers_are_removed_and_counted(text, clean, removed):
    assert remove_special_tokens(text, COMMON_SPECIAL_TOKENS) == (clean, removed)


@pytest.mark.parametrize("text", [
    "Final answer: [[5.00, 0.0100], [5.20, -0.0020]]", "keep speed < 5 m/s and gap > 2 m", "a <3 b",
    "the sign says <STOP>", "pipes | and || here", "[IMPORTANT] brake", "<think>slow</think>",
])
def test_ordinary_answer_text_is_left_alone(text):
    assert remove_special_tokens(text, COMMON_SPECIAL_TOKENS) == (text, {})


def _api(server, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "sk-test-tokens")
    return load_backbone("openai-compatible", model="m", base_url=server.url, api_key_env=KEY_ENV, backoff_s=0.01)


def test_stage1_answers_reach_stage2_without_a_servers_special_tokens(ds, chat_server, monkeypatch):
    frame, motion = at_keyframe(ds, 12)

    def reply(body):
        text = user_text(body)
        return ANSWER if "Final answer:" in text else "A truck<|image_pad|><|image_pad|> ahead; keep the lane.<|im_end|>"
    chat_server.reply = reply
    r = Planner(_api(chat_server, monkeypatch)).plan(frame, motion)
    assert r.status == "complete"
    stage2 = user_text(chat_server.requests[-1]["body"])
    assert "A truck ahead; keep the lane." in stage2 and "<|" not in stage2
    for key in STAGE1_KEYS:
        assert r.stages[key].output == "A truck ahead; keep the lane."
        assert r.stages[key].removed_tokens == {"<|image_pad|>": 2, "<|im_end|>": 1}
    assert r.intent == "A truck ahead; keep the lane."  # what the next keyframe's prompt gets
    assert r.stages["trajectory"].removed_tokens == {}
    assert [n for n in r.notes if "special tokens" in n] == [
        f"stage {key} answer: 3 special tokens of the model removed (<|image_pad|> x2, <|im_end|> x1), "
        f"so that no later prompt carries them." for key in STAGE1_KEYS]


def test_a_local_model_plans_with_its_image_token_in_edited_stage1_text(ds, tiny_vlm_root):
    """The processor of a tiny real Qwen2-VL raises when a prompt's text holds <|image_pad|> (one image,
    more image tokens than it has features for); the tokenizer's own set is removed, nothing more."""
    frame, motion = at_keyframe(ds, 12)
    bb = load_backbone("transformers", model=str(build_tiny_vlm("qwen2_vl", tiny_vlm_root)), max_new_tokens=4)
    edited = {"scene_description": "A bus <|image_pad|> ahead <image> [INST].",
              "critical_objects": "none", "driving_intent": "keep<|im_end|> the lane"}
    r = Planner(bb, retries=0).plan(frame, motion, stage1=edited)
    assert r.stages["scene_description"].output == "A bus ahead <image> [INST]."  # not Qwen's tokens: plain text
    assert r.intent == "keep the lane"
    assert "A bus ahead <image> [INST]." in r.stages["trajectory"].prompt
    assert [n for n in r.notes if "special token" in n] == [
        f"stage {name} edited text: 1 special token of the model removed ({token} x1), so that no later prompt "
        f"carries them." for name, token in (("scene_description", "<|image_pad|>"), ("driving_intent", "<|im_end|>"))]
