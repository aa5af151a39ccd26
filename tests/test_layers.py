"""The layers hold: planner <- tuning <- harness.sim <- harness.ci (and harness.pilot) <- the application.

An AST scan of every module (imports inside functions included): a module
imports only from its own layer or the ones below. ``harness.pilot`` and
``harness.ci`` sit side by side above the simulation core and do not import
each other. ``aircraft`` and ``scenarios`` are data packages under everything.
``harness/recording.py`` is the Rerun adapter (an external-API adapter like
the JSBSim one, importing nothing of heliturn but ``planner``): it counts with
the simulation core, which writes a run's recording, though its path stays
at the top of ``harness/``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("aircraft", "scenarios", "planner", "tuning", "harness")

# (prefix, layer); the longest matching prefix wins
LAYERS = (
    ("aircraft", 0), ("scenarios", 0),
    ("planner", 1),
    ("tuning", 2),
    ("harness", 3), ("harness.sim", 3), ("harness.recording", 3),
    ("harness.ci", 4), ("harness.pilot", 4),
    ("harness.cli", 5), ("harness.demo", 5), ("harness.flown", 5),
)
SIDE_BY_SIDE = {("harness.ci", "harness.pilot"), ("harness.pilot", "harness.ci")}


def _group(module: str) -> tuple[str, int] | None:
    best = None
    for prefix, layer in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    return best


def _modules(root: Path = ROOT) -> list[tuple[str, Path]]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out.append((".".join(parts), path))
    return out


def _imports(module: str, path: Path) -> list[tuple[str, int]]:
    """(imported module, line) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # "from pkg import mod" imports pkg.mod when that is a module of ours
            out.append((target, node.lineno))
            out.extend((f"{target}.{a.name}", node.lineno) for a in node.names)
    return out


def _violations(root: Path = ROOT) -> list[str]:
    known = {m for m, _ in _modules(root)}
    bad = []
    for module, path in _modules(root):
        mine = _group(module)
        assert mine is not None, f"{module}: in no layer (add it to LAYERS)"
        for target, line in _imports(module, path):
            if target not in known:
                continue
            theirs = _group(target)
            if theirs is None:
                continue
            if theirs[1] > mine[1] or (mine[0], theirs[0]) in SIDE_BY_SIDE:
                bad.append(f"{path.relative_to(root)}:{line}: {module} ({mine[0]}) imports {target} ({theirs[0]})")
    return bad


def test_every_module_is_in_a_layer_and_no_import_goes_up():
    assert len(_modules()) > 40
    bad = _violations()
    assert not bad, "\n".join(bad)


def test_the_scan_sees_an_upward_import(tmp_path):
    """The check can fail: a planner module that imports the harness (inside a function) is reported."""
    import shutil

    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("*.pyc", "data", "logs_data"))
    (tmp_path / "planner" / "bad.py").write_text("def f():\n    from harness.sim import loop\n")
    (tmp_path / "harness" / "ci" / "bad.py").write_text("from ..pilot import demos\n")
    bad = _violations(tmp_path)
    assert any("planner.bad (planner) imports harness.sim.loop (harness.sim)" in b for b in bad), bad
    assert any("harness.ci.bad (harness.ci) imports harness.pilot.demos (harness.pilot)" in b for b in bad), bad
    assert {b.split(":")[0] for b in bad} == {"planner/bad.py", "harness/ci/bad.py"}, bad


@pytest.mark.parametrize("module", ["jsbsim", "filterpy", "rerun"])
def test_each_external_library_is_imported_by_one_module_of_harness(module):
    users = sorted({m for m, p in _modules() if m.startswith("harness")
                    for t, _ in _imports(m, p) if t == module or t.startswith(module + ".")})
    assert len(users) == 1, users
