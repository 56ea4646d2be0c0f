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
    from cvr.codecs.abc import BUILTIN

    owners = {"cvr.formats.raw", "cvr.formats.latent", "cvr.integrity", "cvr.outputs"}
    for name, path in modules().items():
        text = path.read_text()
        if name in owners or any(name.startswith(f"{module.rpartition('.')[0]}.") for module in BUILTIN.values()):
            continue  # a store codec's package writes and reads its part of latent.zarr
        for line in text.splitlines():
            if "zarr.open_group(" in line and 'mode="r")' in line:
                raise AssertionError(f"{name} opens a store raw: {line.strip()}")


def _literals(path: Path) -> set[str]:
    """Every string constant of a module but its docstrings (prose may name anything)."""
    tree = ast.parse(path.read_text())
    docs = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)}
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and id(n) not in docs}  # fmt: skip


def _member_names(path: Path) -> set[str]:
    """The string constants a module uses to reach into a Zarr group: ``group["name"]``,
    ``"name" in group``, ``group.create_array("name", ...)`` (and create_group, open_array)."""
    found = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.Subscript) and isinstance(n.slice, ast.Constant):
            found.add(n.slice.value)
        elif isinstance(n, ast.Compare) and isinstance(n.left, ast.Constant) and isinstance(n.ops[0],
                                                                                           ast.In | ast.NotIn):
            found.add(n.left.value)
        elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.args
              and n.func.attr in ("create_array", "create_group", "open_array", "require_group")
              and isinstance(n.args[0], ast.Constant)):  # fmt: skip
            found.add(n.args[0].value)
    return {v for v in found if isinstance(v, str)}


def _codec_arrays() -> dict[str, set[str]]:
    """Each store codec's package and the names of the arrays and groups its stores hold."""
    from cvr.codecs.abc import BUILTIN, registered

    # BUILTIN names each codec's encoder module; its package is the codec's
    return {BUILTIN[name].rpartition(".")[0]: {a.rstrip("/") for a in cls.reader.ARRAYS}
            for name, cls in registered().items()}  # fmt: skip


#: names of a codec's arrays that are also other things' names elsewhere, so a literal does not
#: tell which is meant: "latent" (the layout's name of latent.zarr, the kind of output it is),
#: "outliers" (the error bound's attr: how many values were kept exactly)
AMBIGUOUS = {"latent", "outliers"}


def test_only_a_codecs_package_names_its_arrays():
    """A module outside a store codec's package that named one of its arrays would be a second
    statement of that codec's layout (the one declaration is its reader's ARRAYS)."""
    for package, arrays in _codec_arrays().items():
        assert arrays, package
        for name, path in modules().items():
            if name == package or name.startswith(f"{package}."):
                continue
            named = sorted(v for v in _member_names(path) for a in arrays - AMBIGUOUS
                           if v == a or v.startswith(f"{a}/"))  # fmt: skip
            assert not named, f"{name} names {package}'s arrays {named}"


def test_the_encode_stage_names_no_codec():
    from cvr.codecs.abc import BUILTIN

    path = modules()["cvr.encode"]
    named = sorted(set(BUILTIN) & _literals(path))
    assert not named, f"cvr.encode names the codecs {named}: it must reach them through the registry"
    reached = sorted(m for m in GRAPH["cvr.encode"] if any(m.startswith(p) for p in BUILTIN.values())
                     or m == "cvr.codecs.corrected")  # fmt: skip
    assert not reached, f"cvr.encode imports {reached}"
    assert not any(isinstance(n, ast.Call) and getattr(n.func, "id", "") == "isinstance"
                   for n in ast.walk(ast.parse(path.read_text()))), "cvr.encode dispatches with isinstance"


#: what lies beneath zarr's public API (see cvr/storage.py)
ZARR_PRIVATE = ("zarr.core", "_async_group", "store_path")


def test_zarr_s_private_api_is_used_by_the_storage_module_alone():
    for name, path in modules().items():
        if name == "cvr.storage":
            continue
        tree = ast.parse(path.read_text())
        used = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        used |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        used |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        found = sorted(u for u in used for p in ZARR_PRIVATE if u == p or u.startswith(f"{p}."))
        assert not found, f"{name} uses zarr's private {found}; go through cvr.storage"
