"""Shared by the benchmark scripts: the repo on sys.path, JSON output, a table printer."""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RESULTS = Path(__file__).parent / "results"


def cpu_clock_for_the_loop():
    """``--clock cpu``: swap the loop's and the evaluation's ``time`` module, in this process only, for one whose
    ``perf_counter`` is this thread's CPU time (``time.thread_time``), and return that clock for the caller's
    own spans: the waits for a core on a shared host are left out of every figure."""
    import time
    import types

    from harness.sim import evaluation, loop

    loop.time = evaluation.time = types.SimpleNamespace(perf_counter=time.thread_time, monotonic=time.monotonic,
                                                        sleep=time.sleep, time=time.time)
    return time.thread_time


def write_result(name: str, payload: dict, out: str | None = None) -> Path:
    path = Path(out) if out else RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"benchmark": name, "machine": {"python": platform.python_version(), "cpu_count": _cpus(),
                                              "platform": platform.platform()}, **payload}
    path.write_text(json.dumps(payload, indent=2, default=str))
    print(f"written {path}")
    return path


def _cpus() -> int:
    import os

    return os.cpu_count() or 1


def table(headers: list[str], rows: list[list]) -> str:
    cells = [[str(h) for h in headers]] + [[f"{c:.4g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
