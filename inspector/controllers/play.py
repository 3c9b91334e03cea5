"""Plan while playing: each keyframe is planned before the timeline moves on, fed the intent of the one before.

A chain starts afresh wherever playing starts; a cached run with the same inputs (and the same
carried intent) is reused instead of planning again.
"""
from __future__ import annotations

KEYFRAME_WAIT_S = 5.0  # how long a step waits for the drawing thread to reach the keyframe


class PlayChain:
    def __init__(self, session):
        self.s = session
        self._last: tuple[str, int, str | None] | None = None  # (scene, keyframe, intent) planned last

    def step(self) -> None:
        """Called by the timeline before each step while playing."""
        s = self.s
        if not s.inputs.plan_while_playing.value or s.closed:
            self._last = None
            return
        view = s.wait_for_target(KEYFRAME_WAIT_S)
        if view is None:
            return
        here = (view.frame.scene_name, view.frame.index_in_scene)
        last = self._last
        follows = last is not None and last[0] == here[0] and last[1] == here[1] - 1
        prev = last[2] if follows and s.inputs.carry_intent.value else None
        carried = prev is not None
        run = s.lookup(s.run_key(view.frame.sample_token, carried))
        if run is not None and (not carried or run.record.previous_intent == prev):
            intent = run.record.intent
        else:
            job = s.planning.start(stage2_only=False, prev_intent=prev)
            if job is None:
                self._last = None
                return
            intent = job.future.result()
        self._last = (here[0], here[1], intent)
