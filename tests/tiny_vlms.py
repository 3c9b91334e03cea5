"""Tiny random-weight vision-language models of the four real architectures, built offline.

Qwen2-VL, Qwen2.5-VL, LLaVA-NeXT and Llama-3.2-Vision (Mllama) with a few layers, a byte-level BPE
tokenizer trained here on driving words and the default prompts, and each family's style of chat
template. They go through save_pretrained and load back with AutoProcessor /
AutoModelForImageTextToText exactly like a downloaded checkpoint. Used by the tests (2 layers,
hidden 64: well under 1 MB each) and by benchmarks/planner_bench.py (more layers).
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

KINDS = ("qwen2_vl", "qwen2_5_vl", "llava_next", "mllama")
HEAD_DIM = 16  # Qwen's mrope_section [2, 3, 3] must sum to HEAD_DIM / 2

_WORDS = ["The ego car keeps its lane. A car ahead brakes; a pedestrian waits at the crossing on the right.",
          "Traffic light red green. Turn left, turn right, go straight, slow down, speed up, stop.",
          "Final answer: [[5.00, 0.0100], [5.20, -0.0020]] speed curvature m/s 1/m 0 1 2 3 4 5 6 7 8 9 . , -"]


def _corpus() -> list[str]:
    from openemma.prompts import PromptSet
    return (_WORDS + list(PromptSet.default().prompts.values())) * 20


def _tokenizer(special: list[str], bos_prefix: str | None = None, **named):
    """A byte-level BPE; every special token the processor uses must be listed, or it is split into bytes."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    tok.train_from_iterator(_corpus(), trainer=trainers.BpeTrainer(
        vocab_size=800, special_tokens=special, initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False))
    if bos_prefix:
        tok.post_processor = processors.TemplateProcessing(
            single=f"{bos_prefix} $A", pair=f"{bos_prefix} $A {bos_prefix} $B",
            special_tokens=[(bos_prefix, tok.token_to_id(bos_prefix))])
    return PreTrainedTokenizerFast(tokenizer_object=tok, **named)


def _text_sizes(hidden: int, layers: int) -> dict:
    heads = hidden // HEAD_DIM
    return dict(hidden_size=hidden, intermediate_size=2 * hidden, num_hidden_layers=layers,
                num_attention_heads=heads, num_key_value_heads=max(1, heads // 2))


_QWEN_TEMPLATE = (
    "{% for m in messages %}"
    "{% if loop.first and m['role'] != 'system' %}<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ m['role'] }}\n"
    "{% if m['content'] is string %}{{ m['content'] }}"
    "{% else %}{% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}")
_QWEN_SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
                 "<|image_pad|>", "<|video_pad|>"]


def _qwen(kind: str, hidden: int, layers: int):
    import transformers as tf
    tok = _tokenizer(_QWEN_SPECIAL, eos_token="<|im_end|>", pad_token="<|endoftext|>")
    tid = tok.convert_tokens_to_ids
    pixels = dict(min_pixels=28 * 28 * 4, max_pixels=28 * 28 * 16)  # a handful of vision tokens per image
    text = dict(vocab_size=len(tok), max_position_embeddings=8192, **_text_sizes(hidden, layers),
                rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": [2, 3, 3]},
                bos_token_id=None, eos_token_id=tid("<|im_end|>"), pad_token_id=tid("<|endoftext|>"))
    ids = dict(image_token_id=tid("<|image_pad|>"), video_token_id=tid("<|video_pad|>"),
               vision_start_token_id=tid("<|vision_start|>"), vision_end_token_id=tid("<|vision_end|>"))
    if kind == "qwen2_vl":
        config = tf.Qwen2VLConfig(text_config=text, vision_config=dict(
            depth=2, embed_dim=32, hidden_size=hidden, num_heads=4, mlp_ratio=2, patch_size=14,
            spatial_merge_size=2, temporal_patch_size=2), **ids)
        model, processor_cls = tf.Qwen2VLForConditionalGeneration(config), tf.Qwen2VLProcessor
    else:
        config = tf.Qwen2_5_VLConfig(text_config=text, vision_config=dict(
            depth=2, hidden_size=32, out_hidden_size=hidden, intermediate_size=64, num_heads=4, patch_size=14,
            spatial_merge_size=2, temporal_patch_size=2, window_size=56, fullatt_block_indexes=[1]), **ids)
        model, processor_cls = tf.Qwen2_5_VLForConditionalGeneration(config), tf.Qwen2_5_VLProcessor
    processor = processor_cls(image_processor=tf.Qwen2VLImageProcessor(**pixels),
                              video_processor=tf.Qwen2VLVideoProcessor(**pixels), tokenizer=tok,
                              chat_template=_QWEN_TEMPLATE)
    return model, processor


def _llava_next(hidden: int, layers: int):
    import transformers as tf
    # llava-v1.6-mistral style: no system turn (the backbone folds system text into the user turn)
    template = (
        "{% for m in messages %}{% if m['role'] == 'user' %}[INST] "
        "{% for c in m['content'] %}{% if c['type'] == 'image' %}<image>\n{% elif c['type'] == 'text' %}{{ c['text'] }}"
        "{% endif %}{% endfor %} [/INST]{% elif m['role'] == 'assistant' %} "
        "{% for c in m['content'] %}{{ c['text'] }}{% endfor %}</s>{% endif %}{% endfor %}")
    tile, patch = 56, 14
    tok = _tokenizer(["<unk>", "<s>", "</s>", "<pad>", "<image>"], bos_prefix="<s>", bos_token="<s>",
                     eos_token="</s>", unk_token="<unk>", pad_token="<pad>")
    pinpoints = [[tile, 2 * tile], [2 * tile, tile], [2 * tile, 2 * tile]]
    config = tf.LlavaNextConfig(
        vision_config=tf.CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                                          num_attention_heads=4, image_size=tile, patch_size=patch, projection_dim=32),
        text_config=tf.LlamaConfig(vocab_size=len(tok), max_position_embeddings=8192, **_text_sizes(hidden, layers),
                                   bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id,
                                   pad_token_id=tok.pad_token_id),
        image_token_index=tok.convert_tokens_to_ids("<image>"), image_grid_pinpoints=pinpoints,
        vision_feature_select_strategy="default", vision_feature_layer=-2, image_seq_length=(tile // patch) ** 2)
    image_processor = tf.LlavaNextImageProcessor(size={"shortest_edge": tile}, crop_size={"height": tile, "width": tile},
                                                 image_grid_pinpoints=pinpoints)
    # the CLS token is the one additional image token; patch_size must match the vision config
    processor = tf.LlavaNextProcessor(image_processor=image_processor, tokenizer=tok, patch_size=patch,
                                      vision_feature_select_strategy="default", num_additional_image_tokens=1,
                                      chat_template=template)
    return tf.LlavaNextForConditionalGeneration(config), processor


def _mllama(hidden: int, layers: int):
    import transformers as tf
    template = (
        "{{ bos_token }}{% for m in messages %}<|start_header_id|>{{ m['role'] }}<|end_header_id|>\n\n"
        "{% if m['content'] is string %}{{ m['content'] }}{% else %}{% for c in m['content'] %}"
        "{% if c['type'] == 'image' %}<|image|>{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}{% endfor %}"
        "{% endif %}<|eot_id|>{% endfor %}"
        "{% if add_generation_prompt %}<|start_header_id|>assistant<|end_header_id|>\n\n{% endif %}")
    special = ["<|begin_of_text|>", "<|end_of_text|>", "<|start_header_id|>", "<|end_header_id|>", "<|eot_id|>",
               "<|image|>", "<|python_tag|>", "<|finetune_right_pad_id|>"]
    tile = 28
    tok = _tokenizer(special, bos_token="<|begin_of_text|>", eos_token="<|eot_id|>",
                     pad_token="<|finetune_right_pad_id|>")
    vision = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_global_layers=1, attention_heads=4,
                  intermediate_layers_indices=[0], vision_output_dim=32 * 2,  # hidden x (intermediate layers + 1)
                  image_size=tile, patch_size=14, max_num_tiles=4)
    text = dict(vocab_size=len(tok), cross_attention_layers=[layers - 1], max_position_embeddings=8192,
                **_text_sizes(hidden, layers), bos_token_id=tok.bos_token_id, eos_token_id=tok.eos_token_id,
                pad_token_id=tok.pad_token_id)
    config = tf.MllamaConfig(vision_config=vision, text_config=text,
                             image_token_index=tok.convert_tokens_to_ids("<|image|>"))
    processor = tf.MllamaProcessor(image_processor=tf.MllamaImageProcessor(size={"height": tile, "width": tile},
                                                                           max_image_tiles=4),
                                   tokenizer=tok, chat_template=template)
    return tf.MllamaForConditionalGeneration(config), processor


def build_tiny_vlm(kind: str, out_dir, hidden: int = 64, layers: int = 2, seed: int = 0) -> Path:
    """Write a random-weight model + processor of `kind` to out_dir/kind (reused if already there)."""
    import torch
    path = Path(out_dir) / kind
    if (path / "config.json").is_file():
        return path
    torch.manual_seed(seed)
    if kind in ("qwen2_vl", "qwen2_5_vl"):
        model, processor = _qwen(kind, hidden, layers)
    elif kind == "llava_next":
        model, processor = _llava_next(hidden, layers)
    elif kind == "mllama":
        model, processor = _mllama(hidden, layers)
    else:
        raise ValueError(f"unknown tiny model {kind!r}; choose one of {KINDS}")
    tmp = path.with_name(path.name + ".partial")
    model.eval().save_pretrained(tmp)
    processor.save_pretrained(tmp)
    os.replace(tmp, path)
    return path


@pytest.fixture(scope="session")
def tiny_vlm_root(tmp_path_factory) -> Path:
    """Session folder holding the four tiny models (built on first use by `tiny_vlm`); it exists from the
    start, as an app given it as --model-dir checks."""
    root = tmp_path_factory.getbasetemp() / "tiny_vlms"
    root.mkdir(exist_ok=True)
    return root


@pytest.fixture(params=KINDS)
def tiny_vlm(request, tiny_vlm_root) -> Path:
    """Each tiny model's directory in turn."""
    return build_tiny_vlm(request.param, tiny_vlm_root)
