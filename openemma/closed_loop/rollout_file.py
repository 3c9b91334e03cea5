"""`rollouts.jsonl`: one line per closed-loop step, and one `end` line per finished rollout.

The file is `evaluation.results_file.ResultsFile`'s kind (append-only, each line synced, a line cut by a kill
dropped on reopening), keyed by (rollout id, step) and (rollout id, "end"). A step line holds what resuming
needs (the ego's state, the other road users', the intent carried), so a killed rollout goes on from its last
whole step and comes out as it would have without the kill.
"""
from __future__ import annotations

import json
from pathlib import Path

from openemma.evaluation.records import RecordError
from openemma.evaluation.results_file import ResultsFile

ROLLOUTS = "rollouts.jsonl"
KINDS = ("step", "end")


class RolloutFile(ResultsFile):
    """The rollouts file of an output folder; `steps(rollout)` and `end(rollout)` read what is there."""

    def __init__(self, path: Path):
        super().__init__(path)

    @staticmethod
    def parse(line: dict) -> dict:
        if line.get("kind") not in KINDS or not isinstance(line.get("rollout"), str):
            raise RecordError("not a closed-loop line: it needs kind (step or end) and rollout")
        if line["kind"] == "step" and not isinstance(line.get("step"), int):
            raise RecordError("a step line needs its step number")
        if not isinstance(line.get("identity"), dict):
            raise RecordError("a closed-loop line needs the rollout's identity")
        return line

    @staticmethod
    def key(line: dict):
        return (line["rollout"], line["step"] if line["kind"] == "step" else "end")

    def steps(self, rollout: str) -> list[dict]:
        """The rollout's step lines, in step order, up to the first missing step."""
        by_step = {r["step"]: r for r in self.records if r["kind"] == "step" and r["rollout"] == rollout}
        out = []
        while len(out) in by_step:
            out.append(by_step[len(out)])
        return out

    def end(self, rollout: str) -> dict | None:
        return self.latest((rollout, "end"))

    def ends(self) -> list[dict]:
        """The last end line of every finished rollout."""
        return list({r["rollout"]: r for r in self.records if r["kind"] == "end"}.values())

    def append(self, line: dict) -> None:
        self.write(line, json.dumps(line, allow_nan=False, ensure_ascii=False))
