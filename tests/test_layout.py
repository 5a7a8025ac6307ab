"""The one-way import rule of docs/ARCHITECTURE (README "Layout"): ``traversability`` (learning)
imports nothing of ``offroad_env`` or pybullet; ``controllers`` (tensors and the observation)
nothing of the simulator either. Checked on the source (AST), so a lazy import inside a function counts too."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


@pytest.mark.parametrize("package,forbidden", [
    ("traversability", ("offroad_env", "pybullet", "controllers", "experiments")),
    # the ensemble's trainer reads the episode files (traversability.dataset): data flows down
    ("controllers", ("offroad_env", "pybullet", "experiments")),
    ("offroad_env", ("controllers", "experiments")),
])
def test_package_imports_point_one_way(package, forbidden):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found under {package}/"
    bad = [f"{f.relative_to(ROOT)} imports {m}" for f in files for m in sorted(imported_modules(f))
           if m.split(".")[0] in forbidden]
    assert not bad, "one-way import rule broken:\n" + "\n".join(bad)


def test_the_rule_detects_a_forbidden_import(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from offroad_env.sim import world\n")
    assert "offroad_env.sim" in imported_modules(src)


@pytest.mark.parametrize("folder", ["examples", "benchmarks", "experiments"])
def test_no_script_edits_the_import_path(folder):
    """Scripts import the installed packages, never each other through sys.path."""
    bad = [f"{f.relative_to(ROOT)}" for f in sorted((ROOT / folder).rglob("*.py")) if "sys.path" in f.read_text()]
    assert not bad, "sys.path edited in: " + ", ".join(bad)
