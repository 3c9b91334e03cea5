"""Plan while playing: each keyframe is planned before the timeline moves on, fed the intent of the one before.

A chain starts afresh wherever playing starts; a cached run with the same inputs (and the same
carried intent) is reused instead of planning again.
"""
from __future__ import annotations

from collections.abc import Callable

from ..tab_model import TabModel
from .planning import Planning

KEYFRAME_WAIT_S = 5.0  # how long a step waits for the drawing thread to reach the keyframe


class PlayChain:
    def __init__(self, model: TabModel, planning: Planning, wait_for_target: Callable[[float], object],
                 is_closed: Callable[[], bool]):
        """`wait_for_target(timeout_s)`: the view once the drawing thread reached the asked keyframe (None: not
        within timeout_s)."""
        self.model, self.planning, self.wait_for_target, self.is_closed = model, planning, wait_for_target, is_closed
        self._last: tuple[str, int, str | None] | None = None  # (scene, keyframe, intent) planned last

    def step(self) -> None:
        """Called by the timeline before each step while playing."""
        inputs = self.model.state.inputs
        if not inputs.plan_while_playing or self.is_closed():
            self._last = None
            return
        view = self.wait_for_target(KEYFRAME_WAIT_S)
        if view is None:
            return
        here = (view.frame.scene_name, view.frame.index_in_scene)
        last = self._last
        follows = last is not None and last[0] == here[0] and last[1] == here[1] - 1
        prev = last[2] if follows and inputs.carry_intent else None
        carried = prev is not None
        run = self.model.lookup(self.model.run_key(view.frame.sample_token, carried))
        if run is not None and (not carried or run.record.previous_intent == prev):
            intent = run.record.intent
        else:
            job = self.planning.start(stage2_only=False, prev_intent=prev)
            if job is None:
                self._last = None
                return
            intent = job.future.result()
        self._last = (here[0], here[1], intent)
