"""The user's input files: find them, tell which array of which file is which (timestep,
variable), and check shapes and dtypes of all of them, reading headers only.

:func:`plan` gives ingest what to read; :func:`read_volume` reads one (Z, Y, X) volume.
"""

from __future__ import annotations

import glob
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cvr import layout, readers, synthetic
from cvr.errors import CvrError
from cvr.readers.base import ArrayInfo, Reader

log = logging.getLogger("cvr")

_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


def natural_key(path: str) -> list:
    """Sort key that puts t2 before t10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def input_section(config: dict) -> dict:
    """The ``input`` options in effect: the synthetic files, or the user's own."""
    if config["synthetic"]["enabled"]:
        k = config["synthetic"]["variables"]
        return {
            **config["input"],
            "format": "npy",
            "glob": str(layout.paths(config)["input"] / "t*.npy"),
            "files": [],
            "variables": [],
            "rename": {f"var{i}": name for i, name in enumerate(synthetic.variable_names(k))},
            "dataset": "{variable}",
            "axis_order": "vzyx",
            "nonfinite": "error",
            # what the synthetic files cannot say: dimensionless concentration-like fields on a
            # grid of micrometres
            "metadata": {"attrs": {"source": "cvr synthetic Ca3SiO5 hydration series (cvr.synthetic)"},
                         "variables": {name: {"units": "1", "long_name": f"{name}, concentration-like field"}
                                       for name in synthetic.variable_names(k)},
                         "axis_units": "um"},
        }
    return config["input"]


def _glob(pattern: str) -> list[Path]:
    return [Path(f) for f in sorted(glob.glob(pattern), key=natural_key)]


def source_files(inp: dict) -> dict[str | None, list[Path]]:
    """The input files, per variable when the glob has ``{variable}`` (else under None).

    Raises CvrError when there are none; the lists are not otherwise checked.
    """
    if inp["files"]:
        if "{variable}" in "".join(inp["files"]):
            raise CvrError("config key input.files: {variable} works in input.glob only.")
        files = [Path(f) for f in inp["files"]]
        for f in files:
            if not f.exists():
                raise CvrError(f"{f}: input file not found (listed in input.files).")
        return {None: files}
    pattern = inp["glob"]
    if not pattern:
        raise CvrError("config keys input.glob and input.files are both empty while synthetic.enabled is false.")
    if "{variable}" not in pattern:
        files = _glob(pattern)
        if not files:
            raise CvrError(f"{pattern}: no input files match this glob.")
        return {None: files}
    if not inp["variables"]:
        raise CvrError(f"{pattern}: the glob has {{variable}}, so input.variables must list the variables.")
    per_variable = {}
    for name in inp["variables"]:
        sub = pattern.replace("{variable}", glob.escape(name))
        per_variable[name] = _glob(sub)
        if not per_variable[name]:
            raise CvrError(f"{sub}: no input files match this glob (variable {name}).")
    return per_variable


def input_paths(config: dict) -> list[str]:
    """Every input file, for Snakemake's rule inputs; empty (not an error) when there are none."""
    try:
        groups = source_files(input_section(config))
    except CvrError:
        return []
    return [str(f) for files in groups.values() for f in files]


@dataclass(frozen=True)
class Entry:
    """Where one variable of one timestep lives: an array in a file, and its t and v index."""

    path: Path
    key: str | None
    t: int | None = None
    v: int | None = None


@dataclass
class Plan:
    """What ingest will read, checked before anything is written."""

    fmt: str
    reader: Reader
    axis_order: str
    source_names: list[str]
    names: list[str]
    labels: list[str]
    entries: list[list[Entry]]  # [timestep][variable]
    shape: tuple[int, int, int]  # (Z, Y, X)
    dtypes: list[np.dtype]  # per variable, as stored in the files
    files: list[Path] = field(default_factory=list)  # every source file, in first-use order

    @property
    def t(self) -> int:
        return len(self.labels)

    @property
    def k(self) -> int:
        return len(self.names)


def _template_regex(template: str) -> re.Pattern:
    parts = re.split(r"(\{variable\}|\{timestep\})", template.lstrip("/"))
    out = []
    for part in parts:
        if part == "{variable}":
            out.append(r"(?P<variable>[^/]+?)")
        elif part == "{timestep}":
            out.append(r"(?P<timestep>[^/]+?)")
        else:
            out.append(re.escape(part))
    return re.compile("^" + "".join(out) + "$")


def _auto_axes(ndim: int, named: bool, path: Path, key: str | None) -> str:
    table = {3: "zyx", 4: "tzyx" if named else "vzyx", 5: None if named else "tvzyx"}
    order = table.get(ndim)
    if order is None:
        what = f"array {key!r}" if key else "the array"
        raise CvrError(f"{path}: {what} has {ndim} axes; set input.axis_order (letters t, v, z, y, x).")
    return order


class _Planner:
    def __init__(self, inp: dict):
        self.inp = inp
        self.groups = source_files(inp)
        first = next(iter(self.groups.values()))[0]
        fmt = inp["format"] if inp["format"] != "auto" else readers.detect_format(first)
        self.fmt = fmt
        self.reader = readers.reader_class(fmt)(inp)
        self._arrays: dict[Path, dict[str | None, ArrayInfo]] = {}
        self._left_out: set[tuple[str, ...]] = set()  # the arrays with fewer axes left out, logged once
        self._held: dict[Path, list] = {}  # each file's variables the template found, before any is left out

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        if path not in self._arrays:
            if not path.exists():
                raise CvrError(f"{path}: input file not found.")
            if path.is_file() and path.stat().st_size == 0:
                raise CvrError(f"{path}: the file is empty.")
            self._arrays[path] = self.reader.arrays(path)
            if not self._arrays[path]:
                raise CvrError(f"{path}: holds no arrays.")
        return self._arrays[path]

    def _file_contents(self, path: Path, variable: str | None) -> list[tuple[str | None, str | None, str | None]]:
        """(source variable name, timestep label, array key) for every array of ``path`` cvr takes."""
        arrays = self.arrays(path)
        if list(arrays) == [None]:  # one unnamed array
            return [(variable, None, None)]
        template = self.inp["dataset"]
        if variable is not None:
            template = template.replace("{variable}", variable)
        if "{variable}" not in template and "{timestep}" not in template:
            key = template.lstrip("/")
            if key not in arrays:
                raise CvrError(f"{path}: has no array {key!r} (input.dataset); it holds {_list(arrays)}.")
            return [(variable, None, key)]
        regex = _template_regex(template)
        found = []
        for key, (shape, _) in arrays.items():
            m = regex.match(key)
            if m and len(shape) >= 3:
                groups = m.groupdict()
                found.append((groups.get("variable", variable), groups.get("timestep"), key))
        if not found:
            raise CvrError(f"{path}: no array matches input.dataset {self.inp['dataset']!r}; it holds {_list(arrays)}.")
        self._held[path] = [v for v, _, _ in found]
        if self.inp["variables"]:  # named: those alone are read (each as it is, or refused by name);
            return [f for f in found if f[0] in self.inp["variables"]] or found  # none here: all, to name them
        # found by the template, none named: the volumes are the arrays with the most axes (a surface
        # field of (time, y, x) beside (time, z, y, x) ones, as CMIP and WRF files hold, left out)
        most = max(len(arrays[key][0]) for _, _, key in found)
        fewer = sorted(key for _, _, key in found if len(arrays[key][0]) < most)
        if fewer and tuple(fewer) not in self._left_out:
            self._left_out.add(tuple(fewer))
            log.info("%s: %s left out (fewer axes than the %d of the volumes); input.variables names what "
                     "to read", path, ", ".join(f"{k} ({len(arrays[k][0])} axes)" for k in fewer), most)  # fmt: skip
        return [f for f in found if len(arrays[f[2]][0]) == most]

    def _axes(self, path: Path, key: str | None, named: bool) -> str:
        shape, _ = self.arrays(path)[key]
        order = self.inp["axis_order"]
        if order == "auto":
            order = _auto_axes(len(shape), named, path, key)
        what = f"array {key!r}" if key else "the array"
        if len(order) != len(shape):
            raise CvrError(f"{path}: {what} has {len(shape)} axes but input.axis_order {order!r} names {len(order)}.")
        if sorted(set(order)) != sorted(order) or not set("zyx") <= set(order):
            raise CvrError(f"config key input.axis_order {order!r} must name z, y and x once each.")
        if named and "v" in order:
            raise CvrError(
                f"{path}: input.axis_order {order!r} has a v axis, but each variable is its own array here."
            )
        return order

    def _steps(self, variable: str | None, files: list[Path]) -> list[tuple[str, dict[str, Entry]]]:
        """(label, {source variable name: Entry}) for every timestep in ``files``."""
        steps = []
        for path in files:
            contents = self._file_contents(path, variable)
            named = variable is not None or any(v is not None for v, _, _ in contents)
            by_step: dict[str | None, list] = {}
            for v, ts, key in contents:
                by_step.setdefault(ts, []).append((v, key))
            for ts in sorted(by_step, key=lambda s: natural_key(s or "")):
                items = by_step[ts]
                order = self._axes(path, items[0][1], named)
                if order != self.axis_order and self.axis_order:
                    raise CvrError(f"{path}: array {items[0][1]!r} has axes {order!r}, others {self.axis_order!r}.")
                self.axis_order = order
                if "t" in order and ts is not None:
                    raise CvrError(f"{path}: input.dataset has {{timestep}}, so input.axis_order cannot have t.")
                n_t = self.arrays(path)[items[0][1]][0][order.index("t")] if "t" in order else 1
                for i in range(n_t):
                    t_index = i if "t" in order else None
                    step: dict[str, Entry] = {}
                    for v, key in items:
                        shape = self.arrays(path)[key][0]
                        if len(shape) != len(order):
                            raise CvrError(f"{path}: array {key!r} has {len(shape)} axes, others {len(order)}.")
                        if "v" in order:
                            for j in range(shape[order.index("v")]):
                                step[f"var{j}"] = Entry(path, key, t_index, j)
                        else:
                            step[v if v is not None else _default_name(key)] = Entry(path, key, t_index)
                    steps.append((_label(path, ts, t_index, len(files)), step))
        return steps

    def plan(self) -> Plan:
        inp = self.inp
        self.axis_order = ""
        groups = [(variable, self._steps(variable, files)) for variable, files in self.groups.items()]
        first_variable, first = groups[0]
        labels = [label for label, _ in first]
        steps = [step for _, step in first]
        for variable, other in groups[1:]:
            if len(other) != len(first):
                raise CvrError(f"{self.groups[variable][0].parent}: variable {variable} has {len(other)} timesteps "
                               f"in its files, but variable {first_variable} has {len(first)}.")  # fmt: skip
            for step, (_, more) in zip(steps, other, strict=True):
                step.update(more)
        axis_order = self.axis_order

        available = list(steps[0])
        wanted = list(inp["variables"]) or available
        for i, step in enumerate(steps):
            missing = [v for v in wanted if v not in step]
            if missing:
                files = list(dict.fromkeys(e.path for e in step.values()))
                where = files[0] if len(files) == 1 else ", ".join(map(str, files))
                held = self._held.get(files[0], list(step)) if len(files) == 1 else list(step)
                raise CvrError(f"{where}: has no variable {missing[0]!r} (timestep {labels[i]}); it holds "
                               f"{list(dict.fromkeys(held))}.")  # fmt: skip
        for old in inp["rename"]:
            if old not in wanted:
                raise CvrError(f"config key input.rename: {old!r} is not one of the variables taken, {wanted}.")
        names = [inp["rename"].get(v, v) for v in wanted]
        for name in names:
            if not _NAME.match(name):
                raise CvrError(f"variable name {name!r} has characters other than letters, digits and _.+-; "
                               f"give it another with input.rename.")  # fmt: skip
        if len(set(names)) != len(names):
            raise CvrError(f"variable names {names} repeat a name; use input.rename.")
        entries = [[step[v] for v in wanted] for step in steps]
        shape, dtypes = self._check(entries, wanted, labels, axis_order)
        files = list(dict.fromkeys(e.path for row in entries for e in row))
        return Plan(self.fmt, self.reader, axis_order, wanted, names, labels, entries, shape, dtypes, files)

    def _check(self, entries, names, labels, axis_order) -> tuple[tuple[int, int, int], list[np.dtype]]:
        """Same (Z, Y, X) everywhere, the same dtype for a variable at every timestep, real numbers."""
        first = entries[0][0]
        ref_shape = None
        dtypes: list[np.dtype] = []
        for k, name in enumerate(names):
            ref = entries[0][k]
            dtype0 = self.arrays(ref.path)[ref.key][1]
            if not (np.issubdtype(dtype0, np.floating) or np.issubdtype(dtype0, np.integer)):
                raise CvrError(f"{ref.path}: variable {name} has dtype {dtype0}, which is not a real number type.")
            dtypes.append(dtype0)
            for i, row in enumerate(entries):
                e = row[k]
                shape, dtype = self.arrays(e.path)[e.key]
                spatial = tuple(int(shape[axis_order.index(a)]) for a in "zyx")
                if ref_shape is None:
                    ref_shape = spatial
                if min(spatial) < 1:
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has (z, y, x) shape "
                                   f"{spatial}; every axis needs at least one voxel.")  # fmt: skip
                if spatial != ref_shape:
                    hint = "" if self.inp["variables"] or i else (  # a staggered grid's variable beside the rest
                        f" (variable {names[0]}'s); name the variables of one grid in input.variables")
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has (z, y, x) shape {spatial}, "
                                   f"but {first.path.name} has {ref_shape}{hint}.")  # fmt: skip
                if dtype != dtype0:
                    raise CvrError(f"{e.path}: variable {name} at timestep {labels[i]} has dtype {dtype}, "
                                   f"but {dtype0} in {ref.path.name}.")  # fmt: skip
        return ref_shape, dtypes


def _list(arrays: dict) -> str:
    names = [str(k) for k in arrays]
    return ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")


def _default_name(key: str | None) -> str:
    return "var0" if key is None else key.rsplit("/", 1)[-1]


def _label(path: Path, ts: str | None, i: int | None, n_files: int) -> str:
    stem = path.name[: -len(".zarr")] if path.name.endswith(".zarr") else path.stem
    inner = ts if ts is not None else (str(i) if i is not None else None)
    if inner is None:
        return stem
    return inner if n_files == 1 else f"{stem}:{inner}"


def plan(config: dict) -> Plan:
    """Find the inputs and check them, reading headers only."""
    return _Planner(input_section(config)).plan()


def spacing(config: dict) -> list[float]:
    """Voxel size (z, y, x): the synthetic voxel edge, or input.spacing for the user's files."""
    if config["synthetic"]["enabled"]:
        return [float(config["synthetic"]["voxel_size_um"])] * 3
    return [float(s) for s in config["input"]["spacing"]]


def read_volume(p: Plan, entry: Entry) -> np.ndarray:
    """One (Z, Y, X) volume in the file's dtype."""
    order = p.axis_order
    index = tuple(entry.t if a == "t" else entry.v if a == "v" else slice(None) for a in order)
    kept = [a for a in order if a in "zyx"]
    arr = p.reader.read(entry.path, entry.key, index)
    return np.ascontiguousarray(arr.transpose([kept.index(a) for a in "zyx"]))
