"""Progress of a long command: runs done of total, failures so far, ETA.

In a terminal, a rich progress bar on stderr. When stderr is not a terminal
(a pipe, a CI log), one plain line every :data:`PLAIN_INTERVAL_S` seconds
(and a last one at the end), so a log shows the work moving without a line
per run::

    heliturn: validation runs 12/20 done, 1 failed, 31 s elapsed, ETA 21 s
"""

from __future__ import annotations

import sys
import time
from typing import IO, Any

PLAIN_INTERVAL_S = 5.0


def _clock(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    if seconds < 60:
        return f"{seconds} s"
    m, s = divmod(seconds, 60)
    if m < 60:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


class Progress:
    """``advance(failed=...)`` once per finished run; ``close()`` at the end (also as a context manager).

    ``done`` may start above 0 (runs resumed from a results file): the ETA is
    then from the rate of the runs flown in this process only.
    """

    def __init__(self, total: int | None, label: str = "runs", *, done: int = 0, failed: int = 0,
                 enabled: bool = True, stream: IO[str] | None = None, interval_s: float = PLAIN_INTERVAL_S,
                 tty: bool | None = None) -> None:
        self.total, self.label = total, label
        self.done, self.failed = done, failed
        self._start_done = done
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.interval_s = interval_s
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self._t0 = time.monotonic()
        self._last_line = self._t0
        self._bar: Any = None
        if enabled and self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, \
                TimeElapsedColumn, TimeRemainingColumn

            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("[red]{task.fields[failed]} failed"), TimeElapsedColumn(),
                                     TextColumn("ETA"), TimeRemainingColumn(),
                                     console=Console(file=self.stream), transient=False)
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, completed=done, failed=failed)

    def eta_s(self) -> float | None:
        flown = self.done - self._start_done
        if self.total is None or flown <= 0:
            return None
        rate = flown / max(1e-9, time.monotonic() - self._t0)
        return (self.total - self.done) / rate

    def line(self) -> str:
        of = f"/{self.total}" if self.total is not None else ""
        eta = self.eta_s()
        return (f"heliturn: {self.label} {self.done}{of} done, {self.failed} failed, "
                f"{_clock(time.monotonic() - self._t0)} elapsed, ETA {'-' if eta is None else _clock(eta)}")

    def advance(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += bool(failed)
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, failed=self.failed)
            return
        now = time.monotonic()
        if now - self._last_line >= self.interval_s:
            self._last_line = now
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif self.done > self._start_done or self.total == 0:
            print(self.line(), file=self.stream, flush=True)
        self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
