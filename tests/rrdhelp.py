"""Reading heliturn's .rrd files back the way the tests check them: layout, tab names, values, the real viewer."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from harness import recording
from harness.recording import blueprint_mismatches, read_blueprint

ROOT = Path(__file__).resolve().parents[1]
SCREENSHOT = ROOT.parent / "shared" / "tools" / "rrd-screenshot"


def tab_names(path: Path) -> set[str]:
    """Names of the blueprint's containers (tabs and panels), read back from the file."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    names = set()
    for chunk in reader.stream(store=reader.blueprints()[-1]):
        batch = chunk.to_record_batch()
        if chunk.entity_path.startswith("/container/") and "ContainerBlueprint:display_name" in batch.schema.names:
            names |= {v[0] if isinstance(v, list) else v for v in batch.column("ContainerBlueprint:display_name")
                      .to_pylist() if v}
    return names


def assert_layout_shows_data(path: Path) -> tuple[list, str | None]:
    problems = blueprint_mismatches(path)
    assert not problems, "\n".join(problems)
    views, timeline = read_blueprint(path)
    assert views
    return views, timeline


def scalars(path: Path, entity: str) -> list[float]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out: list[float] = []
    for chunk in reader.stream():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            if "Scalars:scalars" in batch.schema.names:
                out += [v[0] for v in batch.column("Scalars:scalars").to_pylist() if v]
    return out


def texts(path: Path, entity: str) -> list[str]:
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    out: list[str] = []
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and "TextLog:text" in batch.schema.names:
            out += [v[0] for v in batch.column("TextLog:text").to_pylist() if v]
    return out


def screenshot(rrd: Path, png: Path) -> float:
    if not SCREENSHOT.is_file() or shutil.which("Xvfb") is None:
        pytest.skip("rrd-screenshot or Xvfb not available")
    proc = subprocess.run(["bash", str(SCREENSHOT), str(rrd), "-o", str(png), "--rerun",
                           str(recording.find_rerun_executable())], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    m = re.search(r"data_fraction=([0-9.]+)", proc.stdout)
    assert m, proc.stdout
    return float(m.group(1))
