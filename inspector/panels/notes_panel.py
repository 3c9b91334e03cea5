"""Notes and bookmarks: a note and a bookmark for the keyframe on screen, and the list of all of them
(any tab's), each a jump to its keyframe. Note text is the page user's: shown escaped."""
from __future__ import annotations

from collections.abc import Callable

import viser

from ..notes import Note, NoteConflict, NoteStore
from ..untrusted import as_html, as_markdown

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
        self.gui, self.store, self.jump = gui, store, jump
        self.keyframe: tuple[str, str, int] | None = None  # sample token, scene, index on screen
        self._edited_from = ""  # the stored text the Note field began from: a save may replace only that
        self.bookmark = gui.add_checkbox("Bookmark", False, hint="mark this keyframe to find it again")
        self.text = gui.add_text("Note", "", multiline=True, hint="your note on this keyframe, saved with the runs")
        self.save_button = gui.add_button("Save note", icon=viser.Icon.DEVICE_FLOPPY)
        self.status = gui.add_markdown("")
        self.listing = gui.add_dropdown("Jump to", (PICK,), hint="bookmarked or noted keyframes")
        self.summary = gui.add_markdown("")
        self._by_label: dict[str, Note] = {}
        self._filling = False  # True while the panel itself sets the controls: their callbacks do nothing
        self.save_button.on_click(lambda _: self.save())
        self.bookmark.on_update(lambda _: self._bookmarked())
        self.listing.on_update(lambda _: self._jump())
        self.refresh()

    def show_keyframe(self, sample_token: str, scene_name: str, index: int) -> None:
        """Load the keyframe's note and bookmark into the controls."""
        self.keyframe = (sample_token, scene_name, index)
        note = self.store.get(sample_token)
        self._filling = True
        self.text.value = self._edited_from = note.text if note else ""
        self.bookmark.value = note.bookmark if note else False
        self._filling = False
        self.status.content = ""
        self.refresh()

    def save(self) -> None:
        """Save the Note field's text, unless another tab saved another text meanwhile: then ask."""
        if self.keyframe is None or self._filling:
            return
        token, scene, index = self.keyframe
        mine = self.text.value
        try:
            self._saved(self.store.save_text(token, scene, index, mine, self._edited_from))
        except NoteConflict as conflict:
            self._ask(conflict.stored, mine)

    def _bookmarked(self) -> None:
        """The bookmark alone is saved: the note's text stays the stored one, whatever the field holds."""
        if self.keyframe is None or self._filling:
            return
        token, scene, index = self.keyframe
        self.store.set_bookmark(token, scene, index, self.bookmark.value)
        self.status.content = f"<small>{'Bookmarked' if self.bookmark.value else 'Bookmark removed'}: "\
                              f"{as_markdown(scene)} keyframe {index}.</small>"
        self.refresh()

    def _saved(self, note: Note) -> None:
        if self.keyframe is not None and note.sample_token == self.keyframe[0]:
            self._edited_from = note.text
            self._filling = True
            self.text.value = note.text
            self.bookmark.value = note.bookmark
            self._filling = False
        self.status.content = f"<small>Saved for {as_markdown(note.scene_name)} keyframe {note.index_in_scene}.</small>"
        self.refresh()

    def _ask(self, theirs: Note | None, mine: str) -> None:
        """Another tab saved this keyframe's note since this tab began editing it: show both, let the user pick."""
        token, scene, index = self.keyframe
        stored = theirs.text if theirs else ""
        with self.gui.add_modal("This note was changed in another tab") as modal:
            self.gui.add_html(f"<small>Saved from another tab:</small><pre style='white-space:pre-wrap'>{as_html(stored)}"
                              f"</pre><small>Yours:</small><pre style='white-space:pre-wrap'>{as_html(mine)}</pre>")
            keep_theirs = self.gui.add_button("Keep the other tab's note", color="gray")
            use_mine = self.gui.add_button("Save mine instead")
            keep_both = self.gui.add_button("Keep both, one after the other")

        def decide(text: str | None) -> None:
            modal.close()
            note = self.store.get(token)
            if text is not None:
                note = self.store.save(token, scene, index, text, bool(note and note.bookmark))
            if note is not None:
                self._saved(note)

        keep_theirs.on_click(lambda _: decide(None))
        use_mine.on_click(lambda _: decide(mine))
        keep_both.on_click(lambda _: decide(f"{stored}\n\n{mine}" if stored.strip() else mine))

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
