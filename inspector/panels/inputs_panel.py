"""Planner inputs beyond the prompts: images per request, detections in the prompt,
self-consistency, the input ablations (an image or the history withheld), constrained answers, and the intent
carried from one keyframe to the next while playing.

Every switch that changes a result is part of the run's identity (`run_settings().identity()`), so runs with
different inputs are cached, listed and compared apart.
"""
from __future__ import annotations

from typing import Callable

import viser

from openemma.planner.settings import N_IMAGES_RANGE, N_SAMPLES_RANGE, TEMPERATURE_RANGE, RunSettings

DETECTION_LABELS = {"none": "none", "ground truth (upper bound)": "gt", "detector": "detector"}
# the choices of `openemma-eval --ablate`, label -> RunSettings value
IMAGE_ABLATION_LABELS = {"none": "none", "blank (grey frame)": "blank", "noise": "noise",
                         "another scene's camera": "other-scene"}
HISTORY_ABLATION_LABELS = {"none": "none", "no history": "no-history", "constant (current step repeated)": "constant"}
# `openemma-eval --constrain`
CONSTRAIN_LABELS = {"off": "off", "answer (always n pairs)": "answer"}


class InputsPanel:
    def __init__(self, gui: viser.GuiApi, on_change: Callable[[], None], detector_note: str):
        self.n_images = gui.add_slider("Images per request", *N_IMAGES_RANGE, 1, 1,
                                       hint="1 = the current frame; 10 = the last 5 s (multi-image backbones)")
        self.detections = gui.add_dropdown("Detections in prompt", list(DETECTION_LABELS), initial_value="none",
                                           hint="fills the {detections} placeholder")
        self.detector_note = gui.add_markdown(f"<small>{detector_note}</small>")
        self.image_ablation = gui.add_dropdown(
            "Image ablation", list(IMAGE_ABLATION_LABELS), initial_value="none",
            hint="send a grey frame, noise or the front camera of another scene instead of the camera's images "
                 "(history images too); a backbone that reads no image plans as without it")
        self.history_ablation = gui.add_dropdown(
            "History ablation", list(HISTORY_ABLATION_LABELS), initial_value="none",
            hint="leave the past speeds and curvatures out of the prompt, or repeat the current one")
        self.constrain = gui.add_dropdown(
            "Constrained answer", list(CONSTRAIN_LABELS), initial_value="off",
            hint="the final answer must end with 'Final answer:' and exactly n bounded pairs (a grammar on local "
                 "models, a JSON schema on servers); the reasoning stays free")
        self.n_samples = gui.add_number("Self-consistency samples", 1, min=N_SAMPLES_RANGE[0], max=N_SAMPLES_RANGE[1], step=1,
                                        hint="N stage-2 answers; the trajectory is their per-step median")
        self.temperature = gui.add_number("Sampling temperature", 0.7, min=0.05, max=TEMPERATURE_RANGE[1], step=0.05)
        self.sample_stage1 = gui.add_checkbox("Sample stage 1 too", False)
        self.plan_while_playing = gui.add_checkbox("Plan while playing", False,
                                                   hint="Play runs the planner on each keyframe before moving on")
        self.carry_intent = gui.add_checkbox("Carry intent to the next keyframe", True,
                                             hint="while playing, keyframe t's intent fills {previous_intent} at t+1")
        for handle in (self.n_images, self.detections, self.image_ablation, self.history_ablation, self.constrain,
                       self.n_samples, self.temperature, self.sample_stage1):
            handle.on_update(lambda _: on_change())

    def run_settings(self, carried: bool = False, decoding_temperature: float = 0.0) -> RunSettings:
        """The panel's switches; `carried` when the run gets the previous keyframe's intent."""
        return RunSettings(n_images=int(self.n_images.value), detections=DETECTION_LABELS[self.detections.value],
                           n_samples=int(self.n_samples.value), sample_temperature=float(self.temperature.value),
                           sample_stage1=bool(self.sample_stage1.value), carry_intent=carried,
                           decoding_temperature=decoding_temperature,
                           image_ablation=IMAGE_ABLATION_LABELS[self.image_ablation.value],
                           history_ablation=HISTORY_ABLATION_LABELS[self.history_ablation.value],
                           constrain=CONSTRAIN_LABELS[self.constrain.value])

    def show_settings(self, settings: dict) -> None:
        """Set every switch to a run's stored settings (its identity keys: a loaded variant's)."""
        self.n_images.value = int(settings.get("n_images", 1))
        self.detections.value = next(label for label, v in DETECTION_LABELS.items()
                                     if v == settings.get("detections", "none"))
        self.n_samples.value = int(settings.get("n_samples", 1))
        self.temperature.value = float(settings.get("temperature", self.temperature.value))
        self.sample_stage1.value = bool(settings.get("sample_stage1", False))
        self.show_variant_choices(RunSettings.from_identity(settings))

    def show_variant_choices(self, settings: RunSettings) -> None:
        """Set the ablation and constraint choices to a run's (a loaded variant's) settings."""
        self.constrain.value = next(k for k, v in CONSTRAIN_LABELS.items() if v == settings.constrain)
        self.image_ablation.value = next(k for k, v in IMAGE_ABLATION_LABELS.items() if v == settings.image_ablation)
        self.history_ablation.value = next(k for k, v in HISTORY_ABLATION_LABELS.items()
                                           if v == settings.history_ablation)
