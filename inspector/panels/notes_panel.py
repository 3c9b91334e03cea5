"""Notes and bookmarks: a note and a bookmark for the keyframe on screen, and the list of all of them
(any tab's), each a jump to its keyframe. Note text is the page user's: shown escaped."""
from __future__ import annotations

from collections.abc import Callable

import viser

from ..notes import Note, NoteStore
from ..untrusted import as_markdown

PICK = "(pick a keyframe)"  # always first: picking a listed keyframe again still jumps
LIST_PREVIEW_CHARS = 60


def note_label(note: Note) -> str:
    """'★ scene-0001 · keyframe 3: first words' (the star for a bookmark; keyframes counted from 0, as the
    slider and the camera caption count them)."""
    head = " ".join(note.text.split())
    head = head if len(head) <= LIST_PREVIEW_CHARS else head[:LIST_PREVIEW_CHARS - 1] + "…"
    return f"{'★ ' if note.bookmark else ''}{note.scene_name} · keyframe {note.index_in_scene}" + \
        (f": {head}" if head else "")


class NotesPanel:
    def __init__(self, gui: viser.GuiApi, store: NoteStore, jump: Callable[[str, int], None]):
        self.store, self.jump = store, jump
        self.keyframe: tuple[str, str, int] | None = None  # sample token, scene, index on screen
        self.bookmark = gui.add_checkbox("Bookmark", False, hint="mark this keyframe to find it again")
        self.text = gui.add_text("Note", "", multiline=True, hint="your note on this keyframe, saved with the runs")
        self.save_button = gui.add_button("Save note", icon=viser.Icon.DEVICE_FLOPPY)
        self.status = gui.add_markdown("")
        self.listing = gui.add_dropdown("Jump to", (PICK,), hint="bookmarked or noted keyframes")
        self.summary = gui.add_markdown("")
        self._by_label: dict[str, Note] = {}
        self._filling = False  # True while the panel itself sets the controls: their callbacks do nothing
        self.save_button.on_click(lambda _: self.save())
        self.bookmark.on_update(lambda _: self.save())
        self.listing.on_update(lambda _: self._jump())
        self.refresh()

    def show_keyframe(self, sample_token: str, scene_name: str, index: int) -> None:
        """Load the keyframe's note and bookmark into the controls."""
        self.keyframe = (sample_token, scene_name, index)
        note = self.store.get(sample_token)
        self._filling = True
        self.text.value = note.text if note else ""
        self.bookmark.value = note.bookmark if note else False
        self._filling = False
        self.status.content = ""
        self.refresh()

    def save(self) -> None:
        if self.keyframe is None or self._filling:
            return
        token, scene, index = self.keyframe
        self.store.save(token, scene, index, self.text.value, self.bookmark.value)
        self.status.content = f"<small>Saved for {as_markdown(scene)} keyframe {index}.</small>"
        self.refresh()

    def refresh(self) -> None:
        """List every bookmark and note (those saved in other tabs too)."""
        notes = self.store.listed()
        self._by_label = {note_label(n): n for n in notes}
        self._filling = True
        self.listing.options = (PICK, *self._by_label)
        self.listing.value = PICK
        self._filling = False
        self.summary.content = "\n".join(
            f"- {as_markdown(label)}" for label in self._by_label) or "<small>No bookmarks or notes yet.</small>"

    def _jump(self) -> None:
        note = self._by_label.get(self.listing.value)
        if note is not None and not self._filling:
            self.jump(note.scene_name, note.index_in_scene)
            self._filling = True
            self.listing.value = PICK
            self._filling = False
