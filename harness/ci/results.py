"""Finished runs streamed to a JSON-lines file, one line per run, as they complete.

``RECORD_DIR/results.jsonl`` starts with a header line (format, version and
the suite's fingerprint), then one line per finished run: its key (scenario
file, sample index, seed), its position in the suite (``order``) and its
:class:`~harness.ci.reporting.Outcome`. Each line is flushed and fsynced
before the next run is handed in, so a killed suite keeps every run that
finished; a line torn by SIGKILL is the last one and is cut off (with a note)
when the suite is resumed.

Tables, JUnit, the JSON summary and the validation report read the file
through :class:`StreamedOutcomes`: outcomes are parsed one at a time, in
suite order, never all held at once. What is held per run is its order and
the byte offset of its line (two integers).

Per-run profiles (for the report's profile plot) are kept in the file only
for failed runs and for the first :data:`PROFILE_SAMPLES_PER_SCENARIO`
samples of each scenario, so the file and the plot stay bounded.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import weakref
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from .reporting import Outcome

RESULTS_FILE = "results.jsonl"
RESULTS_FORMAT = "heliturn-results"
RESULTS_VERSION = 1
PROFILE_SAMPLES_PER_SCENARIO = 10  # passing runs whose profiles are kept for the report's plot


class ResumeError(ValueError):
    """``--resume`` on a results file that is not this suite's (other scenarios, weights or options)."""


def run_key(scenario: str, index: int | None, seed: int) -> str:
    """A run's identity in a suite: scenario file, sample index (``-`` for the nominal run) and seed."""
    return f"{scenario}|{'-' if index is None else index}|{seed}"


def fingerprint(parts: dict[str, Any]) -> str:
    """A short hash of what decides a suite's results (scenario files' bytes, weights, options)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def file_digest(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def outcome_from_dict(d: dict[str, Any]) -> Outcome:
    return Outcome(**{k: d[k] for k in Outcome.__dataclass_fields__ if k in d})


class ResultsStore:
    """Appends finished runs to ``path``; with ``resume`` continues a file of the same ``fingerprint_``.

    ``done``: run key -> order of every run already in the file (read on open).
    """

    def __init__(self, path: str | Path, fingerprint_: str, *, resume: bool = False,
                 note: Callable[[str], None] | None = None) -> None:
        self.path = Path(path)
        self.fingerprint = fingerprint_
        self.done: dict[str, int] = {}
        self.failed_before = 0  # failed runs among those already in the file (resume)
        self.index: list[tuple[int, int]] = []  # (order, byte offset of the line)
        note = note or (lambda msg: print(f"heliturn: {msg}", file=sys.stderr))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume and self.path.exists():
            self._reopen(note)
        else:
            if self.path.exists():  # an earlier suite's results are moved aside, not lost
                prev = self.path.with_name(self.path.stem + ".prev.jsonl")
                os.replace(self.path, prev)
                note(f"{self.path}: an earlier suite's results moved to {prev.name} (give --resume to continue one)")
            self._fh = open(self.path, "wb")
            self._write({"format": RESULTS_FORMAT, "version": RESULTS_VERSION, "fingerprint": fingerprint_})

    def _reopen(self, note: Callable[[str], None]) -> None:
        data_end = 0
        with open(self.path, "rb") as fh:
            header = fh.readline()
            try:
                head = json.loads(header)
            except ValueError:
                head = None
            if not isinstance(head, dict) or head.get("format") != RESULTS_FORMAT or not header.endswith(b"\n"):
                raise ResumeError(f"{self.path}: not a heliturn results file; cannot resume from it")
            if head.get("fingerprint") != self.fingerprint:
                raise ResumeError(f"{self.path}: these results are from another suite (other scenario files, "
                                  f"weights or options: fingerprint {head.get('fingerprint')} != "
                                  f"{self.fingerprint}); resume only with the same inputs, or start without --resume")
            data_end = fh.tell()
            while True:
                offset = fh.tell()
                line = fh.readline()
                if not line:
                    break
                if not line.endswith(b"\n"):
                    note(f"{self.path}: the last line was cut off (the suite was killed while writing it): "
                         "that run is flown again")
                    break
                try:
                    rec = json.loads(line)
                    key, order = rec["key"], int(rec["order"])
                except (ValueError, KeyError, TypeError):
                    note(f"{self.path}: an unreadable line at byte {offset} is skipped; that run is flown again")
                    data_end = fh.tell()
                    continue
                self.done[key] = order
                self.index.append((order, offset))
                self.failed_before += not rec.get("outcome", {}).get("passed", False)
                data_end = fh.tell()
        self._fh = open(self.path, "r+b")
        self._fh.truncate(data_end)  # drop a torn last line, so the next line starts clean
        self._fh.seek(data_end)

    def _write(self, obj: dict[str, Any]) -> int:
        offset = self._fh.tell()
        self._fh.write(json.dumps(obj, default=_json_default, allow_nan=True).encode() + b"\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        return offset

    def append(self, key: str, order: int, outcome: Outcome, sample_index: int | None) -> None:
        d = outcome.to_dict()
        if outcome.passed and (sample_index or 0) >= PROFILE_SAMPLES_PER_SCENARIO:
            d["profiles"] = {}
        offset = self._write({"key": key, "order": order, "outcome": d})
        self.done[key] = order
        self.index.append((order, offset))

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def outcomes(self, remove_when_done: bool = False, rmdir_when_done: bool = False) -> "StreamedOutcomes":
        """The file's outcomes in suite order; ``remove_when_done``: the file (and with ``rmdir_when_done``
        its folder, if then empty) is removed when they are closed or collected."""
        self.close()
        return StreamedOutcomes(self.path, sorted(self.index), remove_when_done=remove_when_done,
                                rmdir_when_done=rmdir_when_done)


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


class StreamedOutcomes:
    """The outcomes in a results file, in suite order, parsed one at a time on each iteration.

    Behaves as a read-only sequence for the reports (``len``, iteration,
    truth value); ``transform`` is applied to each outcome as it is read
    (the baseline comparison). ``remove_when_done``: the file is a temporary
    one, removed when this object is closed or collected.
    """

    def __init__(self, path: Path, index: list[tuple[int, int]], *, remove_when_done: bool = False,
                 rmdir_when_done: bool = False, transforms: tuple[Callable[[Outcome], None], ...] = ()) -> None:
        self.path = path
        self._offsets = [off for _, off in index]
        self._transforms = transforms
        self._finalizer = (weakref.finalize(self, _remove, str(path), rmdir_when_done)
                           if remove_when_done else None)

    def __len__(self) -> int:
        return len(self._offsets)

    def __bool__(self) -> bool:
        return bool(self._offsets)

    def __iter__(self) -> Iterator[Outcome]:
        with open(self.path, "rb") as fh:
            for off in self._offsets:
                fh.seek(off)
                o = outcome_from_dict(json.loads(fh.readline())["outcome"])
                for t in self._transforms:
                    t(o)
                yield o

    def with_transform(self, fn: Callable[[Outcome], None]) -> "StreamedOutcomes":
        """The same outcomes, each passed through ``fn`` (in place) as it is read."""
        self._transforms = self._transforms + (fn,)
        return self

    def close(self) -> None:
        if self._finalizer is not None:
            self._finalizer()


def _remove(path: str, rmdir: bool = False) -> None:
    try:
        os.unlink(path)
        if rmdir:
            os.rmdir(os.path.dirname(path))
    except OSError:
        pass


def temporary_results_path() -> Path:
    fd, name = tempfile.mkstemp(prefix="heliturn-results-", suffix=".jsonl")
    os.close(fd)
    os.unlink(name)
    return Path(name)


def read_results(path: str | Path) -> Iterable[dict[str, Any]]:
    """Every complete run line of a results file (header skipped, a torn last line ignored)."""
    with open(path, "rb") as fh:
        fh.readline()
        for line in fh:
            if line.endswith(b"\n"):
                try:
                    yield json.loads(line)
                except ValueError:
                    continue
