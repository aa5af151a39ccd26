"""Per-process start-up kept out of each run: ``warm_up`` does the one-time work, and a run flown after it (and
after another run) gives the same numbers, bit for bit, as the same run in a fresh process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from harness.sim.flight import FlightConfig, result_to_json, run_flight, warm_up

_WALL = ("loop_wall_s", "airstart_wall_s", "reconstruct_wall_s", "real_time_factor")

# one sample with the parts that carry state: turbulence (JSBSim's generator), a seeded sensor model, a lossy link
_SAMPLE = "FlightConfig(heading_change_deg=-60.0, seed=4, turbulence='light', wind_kt=8.0, link_loss_pct=2.0)"


def _fingerprint(result) -> dict:
    """Every metric but wall times, and an exact sum of every series (as float.hex)."""
    out = {k: v for k, v in result_to_json(result).items() if k not in _WALL and k != "files"}
    for group in ("truth", "estimate", "sensors"):
        for k, a in getattr(result, group).items():
            out[f"{group}.{k}"] = float(np.sum(np.asarray(a, dtype=float))).hex()
    rec = result.reconstructed
    out["reconstructed.phi_dot"] = float(np.sum(rec.phi_dot)).hex()
    return json.loads(json.dumps(out, default=str))


_FRESH = f"""
import json, sys
sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
from test_per_run_cost import _fingerprint
from harness.sim.flight import FlightConfig, run_flight
print(json.dumps(_fingerprint(run_flight({_SAMPLE}))))
"""


@pytest.mark.slow
def test_a_run_after_warm_up_and_another_run_equals_the_same_run_in_a_fresh_process():
    fresh = subprocess.run([sys.executable, "-c", _FRESH], capture_output=True, text=True, timeout=300)
    assert fresh.returncode == 0, fresh.stderr
    expected = json.loads(fresh.stdout.strip().splitlines()[-1])
    warm_up()
    before = run_flight(FlightConfig(heading_change_deg=90.0, seed=11))  # another run first, in this process
    assert before.ok, before.message
    got = _fingerprint(run_flight(eval(_SAMPLE)))  # noqa: S307  (a constant of this file)
    assert got.keys() == expected.keys()
    diff = {k: (got[k], expected[k]) for k in got if got[k] != expected[k]}
    assert not diff, diff


def test_warm_up_does_the_one_time_work_in_a_fresh_process():
    code = ("import sys, time\n"
            "from harness.sim.flight import warm_up\n"
            "from planner import nlp\n"
            "assert 'harness.sim.mavlink_link' not in sys.modules and not nlp._PLANNERS\n"
            "warm_up()\n"
            "print(sorted(k[1] for k in nlp._PLANNERS), 'harness.sim.mavlink_link' in sys.modules,"
            " 'pymavlink.dialects.v20.common' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[100] True True"


def test_warm_up_names_an_unknown_aircraft():
    with pytest.raises(Exception, match="unknown aircraft 'no-such-heli'"):
        warm_up("no-such-heli")
