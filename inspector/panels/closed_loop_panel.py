"""The Scene tab's Closed loop folder: run a rollout from the shown keyframe (traffic, ego model, step limit), and
open a rollout of a folder as a scene; below, how the rollout on screen ended and its scores."""
from __future__ import annotations

from collections.abc import Callable

import viser

from openemma.metrics import finite

from ..untrusted import as_markdown

NONE = "(no rollouts found)"
TRAFFIC_HINTS = "log: the others drive as scripted; reactive: cars behind keep a gap (IDM), pedestrians wait"
EGO_HINTS = "convention: the plan's first step as the method integrates it; bicycle: a kinematic bicycle with limits"
SCORES = (("route_completion", "route completion", "{:.1%}"), ("driving_score", "driving score", "{:.3f}"),
          ("off_road_s", "off road", "{:.1f} s"), ("l2_mean_m", "L2 mean", "{:.2f} m"), ("l2_max_m", "worst", "{:.2f} m"),
          ("planner_s_mean", "planner per step", "{:.2f} s"))


def scores_text(scores: dict) -> str:
    """'route completion 72.6% · driving score 0.436 · ...' (absent or non-finite scores left out)."""
    parts = []
    for key, name, fmt in SCORES:
        value = finite(scores.get(key))
        if value is not None:
            parts.append(f"{name} {fmt.format(value)}")
    return " · ".join(parts)


class ClosedLoopPanel:
    def __init__(self, gui: viser.GuiApi, max_steps: int, start: Callable[[], None],
                 refresh: Callable[[], list[str]], open_: Callable[[str], None]):
        """`start()`: Closed loop pressed; `refresh()`: the rollouts to list, by label; `open_(label)`: open one."""
        self._refresh = refresh
        gui.add_markdown("<small>The planner drives the demo world from the shown keyframe: every 0.5 s the world "
                         "renders the camera and LiDAR where the car really is, the loaded backbone plans with this "
                         "tab's prompts and planner inputs, and the car executes the plan's first 0.5 s. Each step "
                         "shows as a keyframe of a scene of its own.</small>")
        self.traffic = gui.add_dropdown("Traffic", ("log", "reactive"), initial_value="log", hint=TRAFFIC_HINTS)
        self.ego_model = gui.add_dropdown("Ego model", ("convention", "bicycle"), initial_value="convention",
                                          hint=EGO_HINTS)
        self.max_steps = gui.add_number("Max steps", 0, min=0, max=max_steps, step=1,
                                        hint="0: to the scene's last keyframe")
        self.run = gui.add_button("Closed loop", icon=viser.Icon.STEERING_WHEEL, color="grape",
                                  hint="a rollout from the shown keyframe; Cancel stops it, keeping its steps")
        self.ending = gui.add_markdown("")
        self.rollouts = gui.add_dropdown("Rollouts", [NONE], initial_value=NONE,
                                         hint="rollouts.jsonl files of this server's results folders and of this "
                                              "inspector's own rollouts, newest first")
        self.refresh = gui.add_button("Refresh list", icon=viser.Icon.REFRESH, color="gray")
        self.open = gui.add_button("Open rollout", icon=viser.Icon.FOLDER_OPEN)
        self.run.on_click(lambda _: start())
        self.refresh.on_click(lambda _: self.list_rollouts())
        self.open.on_click(lambda _: self.rollouts.value != NONE and open_(self.rollouts.value))

    @property
    def options(self) -> tuple[str, str, int | None]:
        """(traffic, ego model, max steps or None for the scene's end)."""
        steps = int(self.max_steps.value)
        return self.traffic.value, self.ego_model.value, steps if steps > 0 else None

    def list_rollouts(self) -> None:
        labels = self._refresh() or [NONE]
        keep = self.rollouts.value if self.rollouts.value in labels else labels[0]
        self.rollouts.options = labels
        self.rollouts.value = keep

    def set_busy(self, busy: bool) -> None:
        self.run.disabled = busy

    def show(self, scene_name: str | None, step: int | None, n_steps: int, ending_text: str | None,
             scores: dict | None) -> None:
        """The rollout on screen: its step, how it ended and its scores (nothing: a dataset keyframe)."""
        if scene_name is None:
            self.ending.content = ""
            return
        head = f"**{as_markdown(scene_name)}** · step {step + 1} of {n_steps}"
        if ending_text is None:
            self.ending.content = f"<small>{head} · not ended (running, or cancelled: resumable)</small>"
            return
        self.ending.content = (f"<small>{head}  \nEnded: {as_markdown(ending_text)}  \n"
                               f"{as_markdown(scores_text(scores or {}))}</small>")
