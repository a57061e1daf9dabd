"""The journal of a fit: every finished simulation run, one JSON line each, in the order the loop
took it in, so that a driver killed mid-training resumes without re-running any of them.

The first line is a header naming what was trained (problem, sampler, seed, runs in flight, the
training settings other than the budgets); a journal written by another command is refused
(`JournalError`), so a changed problem never reuses stale results. Every other line is one run:

    {"index": i, "status": "ok", "x_unit": [...], "a": [...], "eps": e, "attempts": k, "errors": [...],
     "qois": [...], "cost": c}
    {"index": i, "status": "failed", ..., "attempts": k, "errors": [...], "error": "the last one"}

``errors`` are those of the attempts that failed, in order (a run that succeeded at its second
attempt has one).

``index`` is the run's place in submission order (its noise stream is ``[seed, 7, index]``).
Each line is flushed and synced to disk before the loop goes on. A last line cut short by a
kill is dropped when the journal is reopened (that run is simply run again). The budgets are left
out of the header so that a fit can also be resumed with a larger budget, and the settings in
`AFTER_THE_RUNS` are recorded but not compared.
"""

from __future__ import annotations

import json
import os
from collections import deque
from pathlib import Path

import numpy as np

from mavguard.errors import MavguardError


AFTER_THE_RUNS = ("sign_gate", "sign_gate_k", "sign_gate_sure_k", "critic_iters")
"""Training settings (``train_config`` keys) that shape only what is fitted once every run is in
(the sign gate, the shipped critic's iteration cap): a journal written with other values, or
before they existed, holds the same runs. Without this a journal from before ``sign_gate_k`` was
refused, and `make demo` with it."""


def _compared(header: dict) -> dict:
    """``header`` without `AFTER_THE_RUNS` in its ``train_config``."""
    if not isinstance(header.get("train_config"), dict):
        return header
    return {**header, "train_config": {k: v for k, v in header["train_config"].items() if k not in AFTER_THE_RUNS}}


class JournalError(MavguardError, ValueError):
    """A journal cannot be resumed from: ``path`` names it, ``problem`` says why."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"journal {path}: {problem} (delete it, or pass --fresh, to train from scratch)")


def journal_path(out) -> Path:
    """The journal beside a model file: ``MODEL.journal.jsonl``."""
    out = Path(out)
    return out.with_name(out.name + ".journal.jsonl")


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"{type(x).__name__} is not JSON")


class Journal:
    """An append-only run journal at ``path`` for a fit described by ``header``.

    ``entries`` are the runs an earlier driver finished, in its order; the loop replays them
    (`replay`) before running anything new, and `append` records each newly finished run.
    """

    def __init__(self, path, header: dict, fresh: bool = False):
        self.path = Path(path)
        self.header = json.loads(json.dumps(header, default=_plain))  # compare as JSON would read it back
        self.entries: list[dict] = []
        if fresh:
            self.path.unlink(missing_ok=True)
        if self.path.exists():
            self._load()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._write_lines([json.dumps({"journal": self.header}, default=_plain)], "w")

    def _load(self) -> None:
        lines = self.path.read_text().splitlines()
        good = []
        for k, line in enumerate(lines):
            try:
                good.append(json.loads(line))
            except json.JSONDecodeError:
                if k == len(lines) - 1:  # the driver died while writing it: that run is run again
                    break
                raise JournalError(self.path, f"line {k + 1} is not JSON") from None
        if not good or "journal" not in good[0]:
            raise JournalError(self.path, "it has no header line")
        theirs, ours = _compared(good[0]["journal"]), _compared(self.header)
        if theirs != ours:
            diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
            raise JournalError(self.path, f"it was written for another fit (differs in {', '.join(diff)})")
        self.entries = good[1:]
        if len(good) < len(lines):  # rewrite without the torn line, so appends start on a fresh one
            self._write_lines([json.dumps(g, default=_plain) for g in good], "w")

    def _write_lines(self, lines, mode: str) -> None:
        with open(self.path, mode) as f:
            for line in lines:
                f.write(line + "\n")
            f.flush()
            os.fsync(f.fileno())

    def replay(self) -> deque:
        """The finished runs, in the order the earlier driver took them in."""
        return deque(self.entries)

    def append(self, entry: dict) -> None:
        """Record one finished run (flushed and synced before returning)."""
        self._write_lines([json.dumps(entry, default=_plain)], "a")
        self.entries.append(entry)
