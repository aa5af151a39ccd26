"""Progress of a long command: runs done of total, failures so far, ETA.

In a terminal, a rich progress bar on stderr. When stderr is not a terminal
(a pipe, a CI log), one plain line every :data:`PLAIN_INTERVAL_S` seconds
(and a last one at the end), so a log shows the work moving without a line
per run::

    heliturn: validation runs 12/20 done, 1 failed, 31 s elapsed, ETA 21 s

When the count is not known in advance but bounded (a search that stops by
its budget), ``at_most=True`` says so and its ETA is the bound's::

    heliturn: tuning flights 7 done of at most 80 (iteration 3, 1/2 flown), 0 failed, 25 s elapsed, ETA at most 4 min 10 s

:meth:`Progress.finish` then settles the total on what was done.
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

    ``at_most``: ``total`` is an upper bound (a budget), not the count: the
    line says "done of at most" and "ETA at most"; :meth:`finish` sets the
    total to what was done when the work ends early. ``detail`` (also
    :meth:`set_detail`): a note in parentheses after the count.
    ``failed_label``: what a failure is called ("failed").
    ``interval_s``: the plain lines' period (default :data:`PLAIN_INTERVAL_S`, read when made).
    """

    def __init__(self, total: int | None, label: str = "runs", *, done: int = 0, failed: int = 0,
                 enabled: bool = True, stream: IO[str] | None = None, interval_s: float | None = None,
                 tty: bool | None = None, at_most: bool = False, detail: str = "",
                 failed_label: str = "failed") -> None:
        self.total, self.label = total, label
        self.done, self.failed = done, failed
        self._start_done = done
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.interval_s = PLAIN_INTERVAL_S if interval_s is None else interval_s
        self.at_most = at_most and total is not None
        self.detail = detail
        self.failed_label = failed_label
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self._t0 = time.monotonic()
        self._last_line = self._t0
        self._bar: Any = None
        if enabled and self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, \
                TimeElapsedColumn, TimeRemainingColumn

            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("[red]{task.fields[failed]} " + failed_label),
                                     TimeElapsedColumn(), TextColumn("{task.fields[eta]}"), TimeRemainingColumn(),
                                     console=Console(file=self.stream), transient=False)
            self._bar.start()
            self._task = self._bar.add_task(self._bar_description(), total=total, completed=done, failed=failed,
                                            eta=self._eta_word(bar=True))

    def _bar_description(self) -> str:
        """The label, and the detail where the terminal has room for it beside the bar's other columns
        (~50 characters with a short bar: rich would otherwise cut every column short)."""
        text = self.label + (f" ({self.detail})" if self.detail else "")
        return text if len(text) + 50 <= self._bar.console.width else self.label

    def _eta_word(self, bar: bool = False) -> str:
        if not self.at_most:
            return "ETA"
        return "ETA \u2264" if bar else "ETA at most"

    def set_detail(self, detail: str) -> None:
        """The note after the count (shown with the next line or at once in the bar)."""
        self.detail = detail
        if self.enabled and self._bar is not None:
            self._bar.update(self._task, description=self._bar_description())

    def finish(self, detail: str | None = None) -> None:
        """The work ended before its bound (``at_most``): the total becomes what was done."""
        if detail is not None:
            self.detail = detail
        self.total, self.at_most = self.done, False
        if self.enabled and self._bar is not None:
            self._bar.update(self._task, total=self.total, completed=self.done,
                             description=self._bar_description(), eta=self._eta_word(bar=True))

    def eta_s(self) -> float | None:
        flown = self.done - self._start_done
        if self.total is None or flown <= 0:
            return None
        rate = flown / max(1e-9, time.monotonic() - self._t0)
        return (self.total - self.done) / rate

    def line(self) -> str:
        eta = self.eta_s()
        if self.at_most:
            count = f"{self.done} done of at most {self.total}"
        else:
            count = f"{self.done}{f'/{self.total}' if self.total is not None else ''} done"
        detail = f" ({self.detail})" if self.detail else ""
        return (f"heliturn: {self.label} {count}{detail}, {self.failed} {self.failed_label}, "
                f"{_clock(time.monotonic() - self._t0)} elapsed, {self._eta_word()} "
                f"{'-' if eta is None else _clock(eta)}")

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
            self._print_line()

    def _print_line(self) -> None:
        print(self.line(), file=self.stream, flush=True)
        self._printed = (self.done, self.failed, self.total, self.detail)

    def close(self) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        elif ((self.done > self._start_done or self.total == 0)
              and getattr(self, "_printed", None) != (self.done, self.failed, self.total, self.detail)):
            self._print_line()  # the last line, unless the last run's own line already said it
        self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
