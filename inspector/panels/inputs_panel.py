"""Planner inputs beyond the prompts: images per request, detections in the prompt,
self-consistency, and the intent carried from one keyframe to the next while playing.

Every switch that changes a result is part of the run's identity (`run_settings().identity()`), so runs with
different inputs are cached, listed and compared apart.
"""
from __future__ import annotations

from typing import Callable

import viser

from openemma.planner.settings import N_IMAGES_RANGE, N_SAMPLES_RANGE, TEMPERATURE_RANGE, RunSettings

DETECTION_LABELS = {"none": "none", "ground truth (upper bound)": "gt", "detector": "detector"}


class InputsPanel:
    def __init__(self, gui: viser.GuiApi, on_change: Callable[[], None], detector_note: str):
        self.n_images = gui.add_slider("Images per request", *N_IMAGES_RANGE, 1, 1,
                                       hint="1 = the current frame; 10 = the last 5 s (multi-image backbones)")
        self.detections = gui.add_dropdown("Detections in prompt", list(DETECTION_LABELS), initial_value="none",
                                           hint="fills the {detections} placeholder")
        self.detector_note = gui.add_markdown(f"<small>{detector_note}</small>")
        self.n_samples = gui.add_number("Self-consistency samples", 1, min=N_SAMPLES_RANGE[0], max=N_SAMPLES_RANGE[1], step=1,
                                        hint="N stage-2 answers; the trajectory is their per-step median")
        self.temperature = gui.add_number("Sampling temperature", 0.7, min=0.05, max=TEMPERATURE_RANGE[1], step=0.05)
        self.sample_stage1 = gui.add_checkbox("Sample stage 1 too", False)
        self.plan_while_playing = gui.add_checkbox("Plan while playing", False,
                                                   hint="Play runs the planner on each keyframe before moving on")
        self.carry_intent = gui.add_checkbox("Carry intent to the next keyframe", True,
                                             hint="while playing, keyframe t's intent fills {previous_intent} at t+1")
        for handle in (self.n_images, self.detections, self.n_samples, self.temperature, self.sample_stage1):
            handle.on_update(lambda _: on_change())

    def run_settings(self, carried: bool = False, decoding_temperature: float = 0.0) -> RunSettings:
        """The panel's switches; `carried` when the run gets the previous keyframe's intent."""
        return RunSettings(n_images=int(self.n_images.value), detections=DETECTION_LABELS[self.detections.value],
                           n_samples=int(self.n_samples.value), sample_temperature=float(self.temperature.value),
                           sample_stage1=bool(self.sample_stage1.value), carry_intent=carried,
                           decoding_temperature=decoding_temperature)
