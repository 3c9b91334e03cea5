"""What the results panel writes for people: detection quality with the words needed to read it."""
import math

from inspector.panels.results_panel import detection_html

QUALITY = {"n_tp": 0, "n_gt": 31, "n_pred": 4, "precision": 0.0, "recall": 0.0, "mean_translation_error_m": math.nan,
           "mean_scale_error": math.nan, "mean_orientation_error_rad": 3.12}


def test_demo_weights_and_flipped_boxes_are_explained():
    text = detection_html(QUALITY, demo_weights=True)
    assert "0 of 31 found" in text and "trained on synthetic frames only" in text
    assert "back to front" in text and "nan" not in text.lower()


def test_real_weights_and_aligned_boxes_get_no_caveat():
    text = detection_html({**QUALITY, "mean_orientation_error_rad": 0.08}, demo_weights=False)
    assert "synthetic" not in text and "back to front" not in text and "0.08 rad" in text
