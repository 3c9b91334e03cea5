"""The one transformers internal the backbone asks (`image_dedup.takes_encoder_outputs`, which chooses how a
batch's repeated image is encoded once) still answers as each tiny model's family needs: a transformers
upgrade that drops it fails here, naming it."""
from __future__ import annotations

import numpy as np
import pytest
import transformers
from transformers import AutoModelForImageTextToText

from openemma.backbones.image_dedup import image_key, takes_encoder_outputs

# Qwen and LLaVA-NeXT take precomputed image features as `mm_encoder_outputs`; Mllama's cross-attention does not
TAKES_ENCODER_OUTPUTS = {"qwen2_vl": True, "qwen2_5_vl": True, "llava_next": True, "mllama": False}


def test_generate_still_has_the_test_the_backbone_asks():
    assert callable(getattr(transformers.GenerationMixin, "_supports_mm_encoder_outputs", None)), (
        f"transformers {transformers.__version__}: GenerationMixin._supports_mm_encoder_outputs is gone; "
        "openemma/backbones/image_dedup.takes_encoder_outputs needs another way to ask")


def test_each_family_answers_as_its_inputs_need(tiny_vlm):
    model = AutoModelForImageTextToText.from_pretrained(tiny_vlm)
    assert takes_encoder_outputs(model) is TAKES_ENCODER_OUTPUTS[tiny_vlm.name]


@pytest.mark.parametrize("shape", [(4, 6, 3), (6, 4, 3)])
def test_equal_pixels_share_a_key_and_other_sizes_or_pixels_do_not(shape):
    image = np.arange(np.prod(shape), dtype=np.uint8).reshape(shape)
    assert image_key(image) == image_key(image.copy())
    assert image_key(image) != image_key(image.reshape(shape[1], shape[0], 3))
    changed = image.copy()
    changed[0, 0, 0] ^= 1
    assert image_key(image) != image_key(changed)
