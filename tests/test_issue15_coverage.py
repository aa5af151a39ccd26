"""The table of issue 15's classes (tests/ISSUE15_COVERAGE.md) names only tests that exist."""

from __future__ import annotations

import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
TABLE = HERE / "ISSUE15_COVERAGE.md"


def test_every_test_the_table_names_exists():
    refs = re.findall(r"`tests/(test_\w+\.py)(?:::(test_\w+))?`", TABLE.read_text())
    assert len(refs) > 30
    for module, name in refs:
        text = (HERE / module).read_text()
        assert not name or re.search(rf"^def {name}\(", text, re.M), f"{module}::{name} does not exist"


def test_every_class_of_the_issue_has_a_section():
    text = TABLE.read_text()
    for heading in ("## 1. The link", "## 2. Killed runs", "## 3. Overwrites", "## 4. Unbounded", "## 5. Tracebacks",
                    "## How it is checked"):
        assert heading in text
