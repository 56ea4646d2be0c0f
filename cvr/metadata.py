"""What a scientist's files say about their values, carried from ingest to every reader of the store.

Ingest asks the reader (:meth:`cvr.readers.base.Reader.describe`) what each source file says
beside its values, and keeps, in raw.zarr's attrs and then the latent store's (both sealed),

- ``variables``: each variable's attrs (``units``, ``standard_name``, ``long_name``, ...),
  by its name in cvr, less the attrs of the file's own encoding (``_FillValue``,
  ``scale_factor``, ``add_offset``, ...: cvr's values are decoded float32);
- ``global``: the first file's global attrs;
- ``coords``: for each of z, y and x where the file has a coordinate variable along that
  axis, its ``values``, ``attrs`` and its ``name`` in the file;
- ``time``: one number a timestep and their ``attrs`` (CF ``units`` and ``calendar``), from
  the time axis of a file that holds many timesteps or the time coordinate of each file
  that holds one.

``input.metadata`` in the config names what a format cannot say (npy, raw), or overrides
what the files say (``axis_units``: the units of coordinates built from ``input.spacing``).
The xarray engine, ``cvr info``, the NetCDF and ParaView exports read it back through
:func:`grid` and the store's ``metadata`` attr. See docs/formats.md.
"""

from __future__ import annotations

import logging
import math

import numpy as np

log = logging.getLogger("cvr")

#: attrs of how a file encodes its values, not of the values: cvr stores them decoded
ENCODING_ATTRS = {"missing_value", "scale_factor", "add_offset", "coordinates", "chunksizes", "zlib",
                  "complevel", "shuffle", "contiguous", "compression"}  # fmt: skip
#: the longest array attr kept; a longer one is a table, not a description
MAX_ARRAY_ATTR = 64


def json_value(value):
    """An attr's value as JSON holds it (numbers, strings, lists), or None where it cannot be kept."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        items = np.asarray(value).ravel().tolist() if isinstance(value, np.ndarray) else list(value)
        if len(items) > MAX_ARRAY_ATTR:
            return None
        kept = [json_value(v) for v in items]
        return None if any(v is None for v in kept) else (kept[0] if len(kept) == 1 else kept)
    return None


def clean_attrs(attrs: dict) -> dict:
    """``attrs`` with the encoding attrs, private ones (a leading ``_``) and unkeepable values left out."""
    out = {}
    for key, value in (attrs or {}).items():
        key = str(key)
        if key.startswith("_") or key in ENCODING_ATTRS:
            continue
        kept = json_value(value)
        if kept is not None:
            out[key] = kept
    return out


def _is_time(name: str, attrs: dict) -> bool:
    units = str(attrs.get("units", ""))
    return (name == "time" or attrs.get("axis") == "T" or attrs.get("standard_name") == "time"
            or " since " in units)  # fmt: skip


def _numbers(values) -> list | None:
    """A coordinate's values as floats (ints kept exact), or None where they are not numbers."""
    arr = np.asarray(values)
    if arr.dtype.kind in "iu":
        return [int(v) for v in arr.ravel()]
    if arr.dtype.kind == "f" and np.isfinite(arr).all():
        return [float(v) for v in arr.ravel()]
    return None


def gather(p, inp: dict) -> dict:
    """The metadata of plan ``p`` (:class:`cvr.inputs.Plan`), as the store records it."""
    reader, order = p.reader, p.axis_order
    first = p.entries[0]
    described = [reader.describe(e.path, e.key) for e in first]
    variables = {name: clean_attrs(d.get("attrs", {})) for name, d in zip(p.names, described, strict=True)}
    out: dict = {"global": clean_attrs(described[0].get("global", {})), "variables": variables, "coords": {},
                 "time": None}  # fmt: skip
    dims = described[0].get("dims")
    coords = described[0].get("coords", {})
    if dims and len(dims) == len(order):
        for axis in "zyx":
            name = dims[order.index(axis)]
            c = coords.get(name)
            values = None if c is None else _numbers(c["values"])
            if values is not None and len(values) == p.shape["zyx".index(axis)]:
                out["coords"][axis] = {"name": name, "values": values, "attrs": clean_attrs(c["attrs"])}
    out["time"] = _times(p, {first[0].path: described[0]})
    return with_config(out, inp, p)


def _times(p, seen: dict) -> dict | None:
    """One number a timestep and the time coordinate's attrs, where the files have them: the
    values along a file's t axis, or each file's own time coordinate (a scalar, or an axis of
    length one) where a file holds one timestep. ``seen``: the files described already (each
    row's first variable's array), by path; the others are added to it."""
    order = p.axis_order
    found, attrs, name = [], None, None
    for row in p.entries:
        e = row[0]
        if e.path not in seen:
            seen[e.path] = p.reader.describe(e.path, e.key)
        d = seen[e.path]
        here = d.get("coords", {})
        if "t" in order:
            dims = d.get("dims")
            key = dims[order.index("t")] if dims and len(dims) == len(order) else None
            c = here.get(key) if key else None
            index = e.t
        else:
            times = [(n, c) for n, c in here.items()
                     if _is_time(n, c.get("attrs", {})) and np.size(c["values"]) == 1]  # fmt: skip
            key, c = times[0] if times else (None, None)
            index = 0
        values = None if c is None else _numbers(c["values"])
        if values is None:
            return None
        kept = clean_attrs(c["attrs"])
        if attrs is not None and kept.get("units") != attrs.get("units"):
            log.warning("%s: its time units %r differ from the first file's %r; the store keeps no times",
                        e.path, kept.get("units"), attrs.get("units"))  # fmt: skip
            return None
        attrs, name = kept, key
        found.append(values[index])
    return {"name": name, "values": found, "attrs": attrs}


def with_config(meta: dict, inp: dict, p) -> dict:
    """``meta`` with what ``input.metadata`` names laid over it (the config wins)."""
    from cvr.errors import CvrError

    given = inp.get("metadata") or {}
    meta["global"].update(given.get("attrs", {}))
    for name, attrs in given.get("variables", {}).items():
        if name not in meta["variables"]:
            raise CvrError(f"config key input.metadata.variables names {name!r}, which is not one of the "
                           f"variables taken, {p.names}.")  # fmt: skip
        meta["variables"][name].update(attrs)
    time = given.get("time")
    if time:
        values = list(time.get("values", []))
        if values and len(values) != p.t:
            raise CvrError(f"config key input.metadata.time.values has {len(values)} values for {p.t} timesteps.")
        old = meta["time"] or {"name": "time", "values": None, "attrs": {}}
        attrs = {**old["attrs"], **{k: time[k] for k in ("units", "calendar") if k in time}}
        meta["time"] = {"name": old["name"], "values": values or old["values"], "attrs": attrs}
        if meta["time"]["values"] is None:
            raise CvrError("config key input.metadata.time gives units but no values, and the files have no times.")
    origin = given.get("origin")
    if origin:
        for axis, o in zip("zyx", origin, strict=True):
            meta.setdefault("origin", {})[axis] = float(o)
    if given.get("axis_units"):
        meta["axis_units"] = str(given["axis_units"])
    return meta


def with_units(meta: dict | None, name: str) -> str:
    """A variable's name with its units where the source gave them: ``theta (K)``, else ``theta``."""
    units = ((meta or {}).get("variables", {}).get(name) or {}).get("units")
    return f"{name} ({units})" if units else name


def times_text(time: dict | None) -> list | None:
    """The source's times (a store's ``metadata["time"]``) as ISO 8601 text where their CF units
    are dates, else as numbers (with their units); None where the source had none."""
    if not time:
        return None
    units, calendar = time["attrs"].get("units"), time["attrs"].get("calendar", "standard")
    if units and " since " in units:
        try:
            from xarray.coding.times import decode_cf_datetime

            dates = decode_cf_datetime(np.asarray(time["values"]), units, calendar)
            if dates.dtype.kind == "M":
                return [str(v) for v in np.datetime_as_string(dates, unit="s")]
            return [v.isoformat() for v in dates]  # cftime's dates, of a calendar NumPy has not
        except Exception:  # units xarray cannot decode: the numbers, with their units
            pass
    return [f"{v} {units}" if units else v for v in time["values"]]


def grid(meta: dict | None, shape, spacing) -> dict:
    """Each of z, y and x: its coordinate values (float64), attrs, and the origin and spacing
    where the values are evenly spaced (what VTK's ImageData needs), else None for them."""
    meta = meta or {}
    out = {}
    for i, axis in enumerate("zyx"):
        n, d = int(shape[i]), float(spacing[i])
        c = meta.get("coords", {}).get(axis)
        if c is not None:
            values = np.asarray(c["values"], dtype=np.float64)
            steps = np.diff(values)
            even = n < 2 or np.allclose(steps, steps[0], rtol=1e-6, atol=0)
            out[axis] = {"values": values, "attrs": dict(c.get("attrs", {})),
                         "origin": float(values[0]) if n else 0.0,
                         "spacing": (float(steps[0]) if n > 1 else d) if even else None}  # fmt: skip
        else:
            origin = float(meta.get("origin", {}).get(axis, 0.0))
            attrs = {"units": meta["axis_units"]} if meta.get("axis_units") else {}
            out[axis] = {"values": origin + np.arange(n) * d, "attrs": attrs, "origin": origin, "spacing": d}
    return out
