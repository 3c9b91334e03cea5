"""Every value a GUI input takes is checked before a tab acts on it, and no callback can break a tab.

A hand-made websocket message can set any input of a page to any value of its type: a dropdown to a
text that is not one of its options, a number or a slider beyond its bounds, or NaN. viser stores such
a value and calls the input's callbacks. `guard_inputs` puts one check in front of every callback of
every input of a tab, those added later included: a value the widget could not have offered is not
acted on, the widget is set back to its last good value and the page says so; an exception raised by
a callback becomes a page message (its traceback goes to the terminal), and the tab keeps answering.

It reaches viser through `viser_compat`: every input as it enters its GuiApi (`on_every_input`), each
input's list of callbacks (`input_callbacks`), and a page's messages screened so that they can change an
input's value and nothing else (`screen_client_updates`: otherwise a message could replace the callbacks,
and the check with them).
"""
from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import viser

from .messages import describe_failure
from .viser_compat import (
    input_callbacks,
    input_uuid,
    on_every_input,
    replace_input_callbacks,
    screen_client_updates,
    set_value_silently,
    stored_value,
    update_time,
)

log = logging.getLogger(__name__)

Notify = Callable[[str, str, bool], None]
SHOWN_VALUE_CHARS = 40  # of a refused value, in the message


def refusal(handle: Any) -> str | None:
    """Why the handle's value is not one its widget offers (None: it is)."""
    value = stored_value(handle)
    if isinstance(handle, (viser.GuiDropdownHandle, viser.GuiButtonGroupHandle)):
        return None if value in handle.options else "is not one of its choices"
    if isinstance(handle, (viser.GuiNumberHandle, viser.GuiSliderHandle)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return "is not a number"
        low, high = handle.min, handle.max
        if (low is not None and value < low) or (high is not None and value > high):
            return f"is outside {low:g} to {high:g}" if low is not None and high is not None else "is out of range"
    return None


class InputGuard:
    """The check and the exception catching of one tab's inputs."""

    def __init__(self, notify: Notify):
        self.notify = notify
        self._good: dict[str, Any] = {}  # handle uuid -> its last value that passed the check
        self._refused: dict[str, float] = {}  # handle uuid -> update time of the value it refused
        self._lock = threading.Lock()

    def install(self, handle: Any) -> None:
        """Guard `handle`'s callbacks, those it has and those added to it later."""
        callbacks = input_callbacks(handle)
        if not isinstance(callbacks, GuardedCallbacks):
            if refusal(handle) is None:
                self._good[input_uuid(handle)] = stored_value(handle)
            replace_input_callbacks(handle, GuardedCallbacks(self, handle, callbacks))

    def check(self, handle: Any) -> bool:
        """True when the value may be used; else it is set back (without callbacks) and the page told."""
        uuid, why = input_uuid(handle), refusal(handle)
        with self._lock:
            if why is None:
                self._good[uuid] = stored_value(handle)
                return True
            self._refused[uuid] = update_time(handle)
            good = self._good.get(uuid)
            options = getattr(handle, "options", None)
            if options is not None and good not in options:
                good = options[0]
            forged = str(stored_value(handle))[:SHOWN_VALUE_CHARS]
            if good is not None:
                set_value_silently(handle, good)
        label = getattr(handle, "label", "") or "A control"
        self.notify("Value not used", f"{label}: “{forged}” {why}, so it was not used"
                    + (f"; it is back to “{str(good)[:SHOWN_VALUE_CHARS]}”." if good is not None else "."), True)
        return False

    def refused_now(self, handle: Any) -> bool:
        """True while the handle still holds the update its check refused (its other callbacks skip it)."""
        return self._refused.get(input_uuid(handle)) == update_time(handle) or refusal(handle) is not None

    def wrap(self, handle: Any, callback: Callable) -> Callable:
        """`callback`, skipped for a refused value, its exceptions turned into a page message."""
        def guarded(event):
            if self.refused_now(handle):
                return None
            try:
                return callback(event)
            except Exception as exc:  # noqa: BLE001 - one bad event must not stop the tab
                log.exception("a page input's handler failed")
                label = getattr(handle, "label", "") or "A control"
                self.notify("Could not do that", f"{label}: {describe_failure(exc)}", True)
                return None
        guarded.__wrapped__ = callback
        return guarded


class GuardedCallbacks(list):
    """A handle's callbacks: its check first, then every callback wrapped (also when appended later)."""

    def __init__(self, guard: InputGuard, handle: Any, callbacks: list):
        self.guard, self.handle = guard, handle
        super().__init__([self._check] + [guard.wrap(handle, cb) for cb in callbacks])

    def _check(self, _event) -> None:
        self.guard.check(self.handle)

    def append(self, callback: Callable) -> None:
        super().append(self.guard.wrap(self.handle, callback))

    def clear(self) -> None:  # remove_update_callback("all") keeps the check
        del self[1:]


def guard_inputs(gui: viser.GuiApi, notify: Notify) -> InputGuard:
    """Guard every input of `gui` (one tab's), now and later; `notify(title, body, error)` tells the page."""
    guard = InputGuard(notify)
    screen_client_updates(gui)
    on_every_input(gui, guard.install)
    return guard
