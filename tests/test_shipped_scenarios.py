"""Every shipped scenario flown under pytest: one test per file (quick ones unmarked, the rest slow)."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.ci import reporting
from harness.ci.regress import load_scenarios, run_suite
from scenarios import shipped_dir

FILES = sorted(shipped_dir().glob("*.toml"))
BASELINE = shipped_dir() / "baseline.json"


def _param(p: Path):
    quick = 'tags = ["quick"]' in p.read_text()
    marks = [pytest.mark.scenario] + ([] if quick else [pytest.mark.slow])
    return pytest.param(p, id=p.stem, marks=marks)


@pytest.mark.parametrize("path", [_param(p) for p in FILES])
def test_shipped_scenario(path):
    outcomes = run_suite(load_scenarios([path]), workers=1, progress=False)
    reporting.compare_baseline(outcomes, reporting.load_baseline(BASELINE))
    for o in outcomes:
        assert o.passed, f"{o.name}: {o.failures + o.regressions}"
