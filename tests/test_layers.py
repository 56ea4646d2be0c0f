"""The package's layers, read from its imports: stages over libraries, nothing in a circle.

- the CLI (``cli``, ``__main__``) may import anything;
- a stage (one module per DAG rule or subcommand) imports libraries only, never another
  stage or the CLI;
- a library (formats, models, codecs, readers, rendering, metrics of error, plots, ...)
  imports libraries only;
- no module imports itself through others, whether at the top or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cvr"
TOP = {"cvr.cli", "cvr.__main__"}
STAGES = {f"cvr.{name}" for name in ("synth", "ingest", "normalise", "train", "encode", "decode", "metrics",
                                     "render", "filters", "report", "viewer", "info")}  # fmt: skip


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports(path: Path, known: set[str]) -> set[str]:
    """Every cvr module ``path`` imports, at the top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cvr"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cvr"):
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in known)
    return {m for m in found if m in known} - {module_name(path)}


GRAPH = {name: imports(path, set(modules())) for name, path in modules().items()}


def test_the_stages_named_exist():
    assert set(GRAPH) >= STAGES, STAGES - set(GRAPH)


@pytest.mark.parametrize("name", sorted(set(GRAPH) - TOP))
def test_a_module_imports_no_stage_and_not_the_cli(name):
    upward = sorted(m for m in GRAPH[name] if m in STAGES | TOP and not name.startswith(f"{m}."))
    assert not upward, f"{name} imports {upward}"


def test_nothing_imports_in_a_circle():
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(name: str) -> None:
        state[name] = 1
        path.append(name)
        for dep in sorted(GRAPH[name]):
            if name.startswith(f"{dep}.") or dep.startswith(f"{name}."):
                continue  # a package and its own modules
            if state.get(dep) == 1:
                cycle = [*path[path.index(dep) :], dep]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if dep not in state:
                visit(dep)
        path.pop()
        state[name] = 2

    for name in sorted(GRAPH):
        if name not in state:
            visit(name)


def test_every_on_disk_format_is_opened_by_its_owner_only():
    """Only the format modules (and the checksummed open itself) call zarr.open_group to read."""
    owners = {"cvr.formats.raw", "cvr.formats.latent", "cvr.integrity", "cvr.outputs"}
    for name, path in modules().items():
        text = path.read_text()
        if name in owners:
            continue
        for line in text.splitlines():
            if "zarr.open_group(" in line and 'mode="r")' in line:
                raise AssertionError(f"{name} opens a store raw: {line.strip()}")
