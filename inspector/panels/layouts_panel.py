"""The Layouts folder of the Scene tab: save the tab's layout under a name, open a saved one."""
from __future__ import annotations

from collections.abc import Callable

import viser

from ..saved_layouts import LayoutFolder, layout_file_name
from .prompt_panel import confirm_replace

NO_LAYOUTS = "(none saved)"


class LayoutPanel:
    """Save the tab's layout under a name; open a saved one."""

    def __init__(self, gui: viser.GuiApi, folder: LayoutFolder, save: Callable[[str, bool], None],
                 open_: Callable[[str], None]):
        """`save(name, replace)` saves the tab's layout; without `replace` it calls `ask_replace` when one
        of that name exists."""
        self.gui, self.folder, self._save = gui, folder, save
        self.name = gui.add_text("Layout name", "", hint="a plain name: letters, digits, spaces, '.', '_' or '-'")
        self.save_button = gui.add_button("Save layout", icon=viser.Icon.DEVICE_FLOPPY,
                                          hint="scene, keyframe, camera, layers, shown and compared variants")
        self.saved = gui.add_dropdown("Saved layouts", (NO_LAYOUTS,))
        self.open_button = gui.add_button("Open layout", icon=viser.Icon.FOLDER_OPEN)
        self.note = gui.add_markdown("<small>A page link cannot carry a layout: start the inspector with "
                                     "--layout NAME to open every new tab on one.</small>")
        self.save_button.on_click(lambda _: save(self.name.value, False))
        self.open_button.on_click(lambda _: self.saved.value != NO_LAYOUTS and open_(self.saved.value))
        self.list()

    def ask_replace(self, name: str) -> None:
        """Ask before saving over the layout `name` (as Save asks before replacing a prompt set)."""
        confirm_replace(self.gui, layout_file_name(name), "A layout", lambda: self._save(name, True))

    def list(self, select: str | None = None) -> None:
        names = self.folder.names()
        self.saved.options = tuple(names) or (NO_LAYOUTS,)
        if select in names:
            self.saved.value = select
