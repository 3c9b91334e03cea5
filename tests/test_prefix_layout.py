"""Stage 1's three questions about one keyframe laid out for prefix caching: system text and image first, the
question last, in the OpenAI-compatible requests and in every transformers template; and the transformers
backbone encodes that image once for the three (Mllama, whose images enter by cross-attention, too)."""
from openemma.backbones import load_backbone
from openemma.planner import Planner
from openemma.prompts import STAGE1_KEYS

from .plan_frames import at_keyframe

KEY_ENV = "OPENEMMA_TEST_API_KEY"


def _common_prefix(seqs) -> int:
    n = 0
    while all(len(s) > n for s in seqs) and len({repr(s[n]) for s in seqs}) == 1:
        n += 1
    return n


def _parts(body) -> list:
    """A chat request as the sequence a server's prefix cache sees: each message's role and content parts in order."""
    parts = []
    for m in body["messages"]:
        parts.append(m["role"])
        parts += [m["content"]] if isinstance(m["content"], str) else m["content"]
    return parts


def test_api_requests_of_a_keyframe_share_system_and_image_before_the_question(ds, chat_server, monkeypatch):
    monkeypatch.setenv(KEY_ENV, "sk-test-prefix")
    frame, motion = at_keyframe(ds, 12)
    bb = load_backbone("openai-compatible", model="m", base_url=chat_server.url, api_key_env=KEY_ENV)
    Planner(bb).run_stage1(frame, motion)
    stage1 = [_parts(q["body"]) for q in chat_server.requests]
    assert len(stage1) == len(STAGE1_KEYS)
    shared = _common_prefix(stage1)
    system = Planner(bb).prompts.render("system")
    for parts in stage1:
        assert shared == len(parts) - 1  # only the question differs, and it comes last
        assert [p if isinstance(p, str) else p["type"] for p in parts] == ["system", system, "user", "image_url",
                                                                            "text"]


def _vision_tower(model):
    inner = model.model
    return next(getattr(inner, a) for a in ("visual", "vision_tower", "vision_model") if hasattr(inner, a))


def test_transformers_stage1_shares_its_prefix_and_encodes_the_image_once(ds, tiny_vlm):
    """Greedy answers as with one request per question; the vision tower sees one image's pixels for three."""
    bb = load_backbone("transformers", model=str(tiny_vlm), max_new_tokens=5, generate_kwargs={"min_new_tokens": 5})
    frame, motion = at_keyframe(ds, 12)
    tower, embed = _vision_tower(bb.model), bb.model.get_input_embeddings()
    seen_pixels, prompts = [], []
    tower.register_forward_pre_hook(
        lambda _, args, kwargs: seen_pixels.append((args[0] if args else kwargs["pixel_values"]).shape[0]),
        with_kwargs=True)
    embed.register_forward_pre_hook(lambda _, args: prompts.append(args[0]) if args[0].shape[1] > 1 else None)

    one_by_one = Planner(bb, batch_stage1=False).run_stage1(frame, motion)
    per_question = list(seen_pixels)
    assert len(per_question) == 3 and len(set(per_question)) == 1
    seen_pixels.clear(), prompts.clear()
    batched = Planner(bb).run_stage1(frame, motion)
    assert {k: s.output for k, s in batched.items()} == {k: s.output for k, s in one_by_one.items()}
    encoded_images = sum(seen_pixels) // per_question[0]
    assert encoded_images == 1

    (ids,) = prompts  # the batch's prefill: three left-padded prompts
    rows = [row[next(i for i, t in enumerate(row) if t != bb._pad):] for row in ids.tolist()]
    config = bb.model.config
    image_token = getattr(config, "image_token_id", None) or config.image_token_index
    last_image = max(max(i for i, t in enumerate(row) if t == image_token) for row in rows)
    system = bb.processor.tokenizer(Planner(bb).prompts.render("system"), add_special_tokens=False)["input_ids"]
    shared = _common_prefix(rows)
    assert last_image < shared  # every image token (and the system text) in the shared prefix
    assert _contains(rows[0][:shared], system[1:-1])
    assert shared < min(len(r) for r in rows)  # the questions differ


def _contains(seq, sub) -> bool:
    return any(seq[i:i + len(sub)] == sub for i in range(len(seq) - len(sub) + 1))
