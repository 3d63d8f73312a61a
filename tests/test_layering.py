"""The dependency direction of docs/design.md, checked by parsing every import.

policy imports no other package of ours; sim imports no other package of ours;
demos may import sim but not policy or studio. Inside studio the rooms import downward
(studio/__init__.py): closed_loop, evaluation, skills and language import no room above
them, teleop not web or cli, web not cli. No module imports itself back through others:
a cycle is refused, lazy imports and TYPE_CHECKING imports included.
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


# studio's rooms: a module in the key may not import any module whose name starts with a value.
ROOMS = {
    "studio.closed_loop": ("studio.web", "studio.cli", "studio.teleop", "studio.evaluation"),
    "studio.evaluation": ("studio.web", "studio.cli", "studio.teleop", "studio.scale"),
    "studio.scale": ("studio.web", "studio.cli", "studio.teleop", "studio.closed_loop", "studio.skills", "studio.language"),
    "studio.skills": ("studio.web", "studio.cli", "studio.teleop", "studio.closed_loop", "studio.evaluation"),
    "studio.language": ("studio.web", "studio.cli", "studio.teleop", "studio.closed_loop", "studio.evaluation"),
    "studio.teleop": ("studio.web", "studio.cli"),
    "studio.web": ("studio.cli",),
}


def module_names() -> dict[str, Path]:
    """Every module of ours by dotted name (a package by its own name)."""
    out = {}
    for package in ("sim", "policy", "demos", "studio"):
        for f in (ROOT / package).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of ours it imports anywhere (``from pkg import name`` counts as
    ``pkg.name`` when that is a module, else as ``pkg``)."""
    modules = module_names()

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                deps.update(r for a in node.names if (r := resolve(a.name)))
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package
                    for _ in range(node.level - 1):
                        up = up.rpartition(".")[0]
                    base = f"{up}.{base}" if base else up
                for a in node.names:
                    full = f"{base}.{a.name}"
                    target = full if full in modules else resolve(base)
                    if target:
                        deps.add(target)
        deps.discard(name)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycles_finds_a_lazy_import_loop() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_itself_back() -> None:
    found = cycles(import_graph())
    assert not found, "import cycles (a lazy or TYPE_CHECKING import still counts):\n" + "\n".join(
        " <-> ".join(c) for c in found)


def test_studio_rooms_import_downward() -> None:
    graph = import_graph()
    bad = [f"{m} imports {d}" for m, deps in sorted(graph.items()) for d in sorted(deps)
           for room, forbidden in ROOMS.items()
           if (m == room or m.startswith(room + ".")) and d.startswith(forbidden)]
    assert not bad, "studio's rooms import upward:\n" + "\n".join(bad)


def test_nothing_points_outside_the_repository() -> None:
    """The design lives in docs/design.md: no file of ours cites a design file or folder beside
    the repository (a clone has neither)."""
    outside = ("../" + "shared", "DESIGN" + ".md")
    suffixes = {".py", ".md", ".js", ".html", ".toml", ".json"}
    skip = {".venv", ".git", "runs", "node_modules", "results"}
    hits = []
    for f in ROOT.rglob("*"):
        if f.suffix not in suffixes or not f.is_file() or skip & set(f.relative_to(ROOT).parts):
            continue
        text = f.read_text(errors="replace")
        hits += [f"{f.relative_to(ROOT)}: {word}" for word in outside if word in text]
    assert not hits, "these files point outside the repository (cite docs/design.md):\n" + "\n".join(hits)
