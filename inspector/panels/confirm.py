"""A question in a modal before an action that loses something (a saved file replaced, a comparison
cleared): the action runs only on its button."""
from __future__ import annotations

from collections.abc import Callable

import viser


def ask(gui: viser.GuiApi, title: str, body_html: str, do_label: str, keep_label: str,
        do_it: Callable[[], None]) -> None:
    """Show `title` and `body_html` (already escaped) with two buttons; `do_it()` runs on `do_label`."""
    with gui.add_modal(title) as modal:
        gui.add_markdown(body_html)
        do = gui.add_button(do_label, color="red")
        keep = gui.add_button(keep_label, color="gray")

    def decide(act: bool) -> None:
        modal.close()
        if act:
            do_it()

    do.on_click(lambda _: decide(True))
    keep.on_click(lambda _: decide(False))
