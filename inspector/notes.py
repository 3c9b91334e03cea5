"""Notes and bookmarks on keyframes, kept in the user cache beside the inspector's runs.

One JSONL file per dataset (notes-<dataset id>.jsonl next to runs-<dataset id>.jsonl), appended to on
every save: the last line of a sample token is its state, so a restart reads back what was saved
last and a crash mid-write loses one line at most. Shared by every tab of the server, as the runs are.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

MAX_NOTE_CHARS = 4000


@dataclass(frozen=True)
class Note:
    sample_token: str
    scene_name: str
    index_in_scene: int
    text: str = ""
    bookmark: bool = False
    saved_unix_s: float = 0.0


class NoteConflict(Exception):
    """Another tab saved a different text since this one began editing; `stored` is that note."""

    def __init__(self, stored: Note):
        super().__init__("the note was changed in another tab")
        self.stored = stored


def notes_path(runs_path: Path) -> Path:
    """The notes file of the dataset whose runs go to `runs_path`."""
    return runs_path.with_name(runs_path.name.replace("runs-", "notes-", 1))


class NoteStore:
    def __init__(self, path: Path | None):
        self.path = path
        self._lock = threading.Lock()
        self._notes: dict[str, Note] = {}
        if path is not None and path.is_file():
            for line in path.read_text(encoding="utf-8").splitlines():
                try:
                    note = Note(**json.loads(line))
                except (json.JSONDecodeError, TypeError):
                    continue  # a line cut short by a crash, or not ours
                self._notes[note.sample_token] = note

    def get(self, sample_token: str) -> Note | None:
        return self._notes.get(sample_token)

    def save(self, sample_token: str, scene_name: str, index_in_scene: int, text: str, bookmark: bool) -> Note:
        """Store this note as given, over whatever is stored (the tab asked its user first)."""
        with self._lock:
            return self._write(Note(sample_token, scene_name, index_in_scene, str(text)[:MAX_NOTE_CHARS],
                                    bool(bookmark), time.time()))

    def save_text(self, sample_token: str, scene_name: str, index_in_scene: int, text: str, edited_from: str) -> Note:
        """Store the note's text, only over the text `edited_from` (what the tab showed when its user began):
        NoteConflict with the stored note when another tab saved a different text since. The bookmark stays."""
        with self._lock:
            stored = self._notes.get(sample_token)
            if (stored.text if stored else "") != str(edited_from)[:MAX_NOTE_CHARS]:
                raise NoteConflict(stored)
            return self._write(Note(sample_token, scene_name, index_in_scene, str(text)[:MAX_NOTE_CHARS],
                                    bool(stored and stored.bookmark), time.time()))

    def set_bookmark(self, sample_token: str, scene_name: str, index_in_scene: int, bookmark: bool) -> Note:
        """Mark or unmark the keyframe; the stored note text stays as it is."""
        with self._lock:
            stored = self._notes.get(sample_token)
            return self._write(Note(sample_token, scene_name, index_in_scene, stored.text if stored else "",
                                    bool(bookmark), time.time()))

    def _write(self, note: Note) -> Note:
        self._notes[note.sample_token] = note
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(asdict(note)) + "\n")
        return note

    def listed(self) -> list[Note]:
        """Bookmarked keyframes and keyframes with a note, in scene and keyframe order."""
        return sorted((n for n in self._notes.values() if n.bookmark or n.text.strip()),
                      key=lambda n: (n.scene_name, n.index_in_scene))
