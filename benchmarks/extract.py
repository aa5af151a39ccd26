"""Turn extraction on a one-hour, 25 Hz log: wall time and peak memory, dense against sparse flying.

    python benchmarks/extract.py [--hours 1] [--out FILE]

Two flights of the same length and rate: *dense* (aerobatic-style: a turn,
a loop or a roll every few seconds, 0.2-0.4 s of level flight between them)
and *sparse* (a turn every 60 s). If memory grew with the number of
candidates, the dense flight would need much more of it. Peak memory is
measured with tracemalloc around ``extract_turns`` alone (the record itself is
made before); wall time is the best of 3.
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

from _common import ROOT, table, write_result  # noqa: F401  (puts the repo on sys.path)

from tests.logfactory import ManoeuvreBuilder, flight_record
from tuning.extract import extract_turns


def build(kind: str, hours: float):
    b = ManoeuvreBuilder(rate_hz=25.0, speed_mps=25.0).level(5)
    duration = hours * 3600.0
    k = 0
    while len(b.rows) * b.dt < duration:
        if kind == "dense":
            step = k % 6
            if step in (0, 2):
                b.turn(90 if step == 0 else -90, 35)
            elif step == 1:
                b.turn(180, 45)
            elif step == 3:
                b.loop(6)
            elif step == 4:
                b.roll(3)
            else:
                b.turn(45, 25)
            b.level(0.2 + 0.1 * (k % 3))
        else:
            b.turn(90 if k % 2 == 0 else -90, 25).level(45)
        k += 1
    return flight_record(b.flight())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    rows, cases = [], []
    for kind in ("dense", "sparse"):
        rec = build(kind, args.hours)
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            rep = extract_turns(rec, 90, 15)
            best = min(best, time.perf_counter() - t0)
        tracemalloc.start()
        rep = extract_turns(rec, 90, 15)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        record_mb = sum(getattr(rec, k).nbytes for k in ("t", "x", "y", "z", "vn", "ve", "vd", "phi", "theta",
                                                           "psi", "p", "q", "r")) / 1e6
        case = {"flight": kind, "duration_s": float(rec.t[-1]), "samples": len(rec),
                "candidates": len(rep.candidates), "kept": len(rep.kept), "wall_s": best,
                "peak_mb": peak / 1e6, "record_mb": record_mb}
        cases.append(case)
        rows.append([kind, round(case["duration_s"] / 60, 1), case["samples"], case["candidates"], case["kept"],
                     round(best, 3), round(peak / 1e6, 1), round(record_mb, 1)])
    print(table(["flight", "min", "samples", "candidates", "kept", "wall s (best of 3)", "peak MB", "record MB"],
                rows))
    write_result("extract", {"hours": args.hours, "target": "one hour at 25 Hz within 2 s", "cases": cases},
                 args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
