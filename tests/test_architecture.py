"""The code's shape (issue 26): modules of at most 450 lines, no import circles, and arrows
only downward: ``mahf`` (light: pydantic at most) <- ``pymeshlab_filters.engine`` (numpy,
scipy) <- ``pymeshlab_filters`` <- ``service``. Read from the sources (every import, also
those inside functions), not from what happens to be loaded."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mahf", "pymeshlab_filters", "service")
MAX_LINES = 450
# the layer of each part, lowest first: a module may import its own layer or lower ones
LAYERS = ["mahf", "pymeshlab_filters.engine", "pymeshlab_filters", "service"]
# what the engine and the light core may import from outside the project
ENGINE_THIRD_PARTY = {"numpy", "scipy", "robust_laplacian", "threadpoolctl", "distributed", "dask"}
LIGHT_THIRD_PARTY = {"pydantic", "numpy", "plyfile", "PIL"}


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The modules ``name`` imports, absolute (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            # "from . import engine" names a module
            found.update(f"{base}.{alias.name}" for alias in node.names
                         if f"{base}.{alias.name}" in MODULES)
    return found


def _project(imported: str) -> str | None:
    """The project module an import names (a module or the package above a name)."""
    while imported:
        if imported in MODULES:
            return imported
        imported = imported.rpartition(".")[0]
    return None


def _layer(name: str) -> int:
    return max(i for i, prefix in enumerate(LAYERS)
               if name == prefix or name.startswith(prefix + "."))


GRAPH = {name: {target for target in map(_project, _imports(name, path))
                if target and target != name}
         for name, path in MODULES.items()}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_is_over_450_lines(name):
    assert len(MODULES[name].read_text().splitlines()) <= MAX_LINES


def test_the_page_scripts_are_under_450_lines_each():
    scripts = sorted((ROOT / "service" / "static").glob("*.js"))
    assert {p.name for p in scripts} >= {"app.js", "form.js", "jobs.js", "view.js", "viewer.js"}
    for script in scripts:
        assert len(script.read_text().splitlines()) <= MAX_LINES, script.name


def test_there_is_no_import_circle():
    order, state = [], {}

    def visit(node: str, path: list[str]) -> None:
        if state.get(node) == "done":
            return
        if state.get(node) == "open":
            cycle = [*path[path.index(node):], node]
            raise AssertionError(" -> ".join(cycle))
        state[node] = "open"
        for target in sorted(GRAPH[node]):
            # a package's __init__ importing its own submodules is its public face, not a
            # circle through the package
            if node.startswith(target + ".") and MODULES[target].name == "__init__.py":
                continue
            visit(target, [*path, node])
        state[node] = "done"
        order.append(node)

    for name in sorted(GRAPH):
        visit(name, [])
    assert len(order) == len(GRAPH)


def test_every_arrow_runs_down_the_layers():
    upward = sorted(f"{name} -> {target}" for name, targets in GRAPH.items()
                    for target in targets if _layer(target) > _layer(name))
    assert upward == []


def test_the_engine_and_the_light_core_import_no_heavier_library():
    for name, path in MODULES.items():
        third = {module.split(".")[0] for module in _imports(name, path)
                 if _project(module) is None} - set(__import__("sys").stdlib_module_names)
        if name.startswith("pymeshlab_filters.engine"):
            assert third <= ENGINE_THIRD_PARTY, (name, third)
        elif name.startswith("mahf"):
            assert third <= LIGHT_THIRD_PARTY, (name, third)


def test_the_graph_is_read_from_the_sources():
    """The reader sees the arrows there are (relative, absolute and in-function imports)."""
    assert "pymeshlab_filters.engine.spectral" in GRAPH["pymeshlab_filters.engine.heat"]
    assert "mahf.choices" in GRAPH["pymeshlab_filters.engine.heat"]
    assert "pymeshlab_filters.pipeline" in GRAPH["service.worker"]     # inside a function
    assert "pymeshlab_filters.engine" in GRAPH["pymeshlab_filters.signals"]
