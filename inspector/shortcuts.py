"""Keyboard shortcuts, registered as viser commands.

viser's client fires a command's hotkey on a key press anywhere in the page except while the user
types in a text field, so editing a prompt never steps the timeline. No shortcut is one of viser's
camera keys (W A S D Q E and the arrows move or turn the 3D view wherever the focus is, whatever else
the key does), so stepping through keyframes never moves the view: J and L step, as in video editors. The commands are also listed
in viser's command palette (Ctrl+K or Cmd+K); the Keyboard shortcuts button opens the same list.
"""
from __future__ import annotations

from collections.abc import Callable

import viser

# hotkey (viser's name) -> what it does; the key as a user reads it
SHORTCUTS: dict[str, tuple[str, str]] = {
    "J": ("J", "Previous keyframe"),
    "L": ("L", "Next keyframe"),
    "space": ("Space", "Play or pause"),
    "R": ("R", "Run this keyframe"),
    "C": ("C", "Compare with the run before the shown one (again: stop comparing)"),
}


def shortcuts_markdown() -> str:
    rows = "\n".join(f"| {key} | {what} |" for key, what in SHORTCUTS.values())
    return ("| Key | Does |\n|---|---|\n" + rows + "\n\nKeys do nothing while you type in a text field. "
            "W A S D Q E and the arrow keys move and turn the 3D view. "
            "Ctrl+K (Cmd+K on a Mac) lists every command.")


class Shortcuts:
    """One command per shortcut, for one browser tab; `actions` maps each hotkey to its action."""

    def __init__(self, gui: viser.GuiApi, actions: dict[str, Callable[[], object]]):
        self.commands = {}
        for hotkey, (_, label) in SHORTCUTS.items():
            command = gui.add_command(label, hotkey=hotkey)
            command.on_trigger(lambda _, act=actions[hotkey]: act())
            self.commands[hotkey] = command
        self.help_button = gui.add_button("Keyboard shortcuts", icon=viser.Icon.KEYBOARD, color="gray")
        self.help_button.on_click(lambda e: self._show_help(e.client))

    @staticmethod
    def _show_help(client: viser.ClientHandle | None) -> None:
        if client is None:
            return
        with client.gui.add_modal("Keyboard shortcuts") as modal:
            client.gui.add_markdown(shortcuts_markdown())
            client.gui.add_button("Close").on_click(lambda _: modal.close())
