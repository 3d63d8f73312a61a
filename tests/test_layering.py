"""The dependency direction of DESIGN.md, checked by parsing every import.

policy imports no other package of ours; sim imports no other package of ours;
demos may import sim but not policy or studio.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"sim", "policy", "demos", "studio", "web_assets"}
FORBIDDEN = {
    "sim": {"policy", "demos", "studio"},
    "policy": {"sim", "demos", "studio"},
    "demos": {"policy", "studio"},
}


def imported_packages(path: Path) -> set[str]:
    """Top-level package names imported anywhere in ``path`` (function bodies included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                names.add(node.args[0].value.split(".")[0])
    return names & OURS


def test_imported_packages_sees_nested_and_dynamic_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text(
        "import os\n"
        "def f():\n    from studio.cli import main\n"
        "import importlib\nimportlib.import_module('policy.unet')\n"
    )
    assert imported_packages(src) == {"studio", "policy"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_dependency_direction(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"package {package}/ has no modules"
    violations = [
        f"{f.relative_to(ROOT)} imports {bad}"
        for f in files
        for bad in sorted(imported_packages(f) & FORBIDDEN[package])
    ]
    assert not violations, "dependency direction broken:\n" + "\n".join(violations)
