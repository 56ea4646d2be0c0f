"""``cvr info STORE``: what a compressed store holds, as ``ncdump -h`` says of a NetCDF file.

Format and version, the codec and its settings, variables (with their units), timesteps
(the source's times where it had them), shape, spacing and coordinates, the source's attrs,
bytes and ratios (with and without the network's weights), the verified PSNR or error
bound, and the source files it was made from; ``--json`` for scripts. Reads the attrs
only (their seal checked), decodes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

from cvr.formats.latent import LatentStore
from cvr.formats.raw import declared_phrase, suspect_phrase
from cvr.metadata import grid, times_text


def describe(path) -> dict:
    """The store's description as a dict (what ``--json`` prints)."""
    store = LatentStore(Path(path), device="cpu")
    a = store.attrs
    b = a["bytes"]
    codec = a.get("codec") or {}
    settings = store.settings()
    t, k, z, y, x = store.shape
    verified = a.get("verified") or {}
    eb = a.get("error_bound")
    provenance = a.get("provenance") or {}
    return {
        "path": str(store.path),
        "format": a["format"], "format_version": a["format_version"], "cvr_version": a.get("cvr_version"),
        "codec": store.method, "label": store.label, "settings": settings,
        "choice": codec.get("choice"),
        "variables": store.variables, "timesteps": store.timesteps,
        "shape": {"time": t, "variable": k, "z": z, "y": y, "x": x},
        "spacing": a.get("spacing"),
        "bytes": {"raw": b["raw_bytes"], "stored": b["total_bytes"], "weights": b.get("decoder_bytes", 0),
                  "ratio_with_weights": b["ratio_with_decoder"], "ratio_without_weights": b["ratio_without_decoder"]},
        "verified": {"mean_psnr_db": verified.get("mean_psnr"),
                     "max_abs_error_normalised": verified.get("max_abs_error_normalised"),
                     "volumes": verified.get("volumes")} if verified else None,
        "error_bound": None if not eb else {"mode": eb["mode"], "max_abs_error": eb["max_abs_error"],
                                             "per_variable": eb["per_variable"]},
        "nonfinite_restored": bool(a.get("nonfinite")),
        "missing_value": list((a.get("nonfinite") or {}).get("missing_value") or []),
        "declared_missing": dict((a.get("nonfinite") or {}).get("declared_missing") or {}),
        "suspected_missing_value": (a.get("provenance") or {}).get("suspected_missing_value") or {},
        "source_files": provenance.get("source_files", []),
        "reader": provenance.get("reader"),
        "units": {name: store.metadata.get("variables", {}).get(name, {}).get("units") for name in store.variables},
        "times": times_text(store.metadata.get("time")),
        "coords": {axis: {"origin": g["origin"], "spacing": g["spacing"], "units": g["attrs"].get("units")}
                   for axis, g in grid(store.metadata, (z, y, x), a.get("spacing", [1.0] * 3)).items()},
        "attrs": store.metadata.get("global", {}),
    }  # fmt: skip


def _axis(axis: str, c: dict) -> str:
    step = f" by {c['spacing']:g}" if c["spacing"] else " (uneven)"
    return f"{axis} from {c['origin']:g}{step}" + (f" {c['units']}" if c["units"] else "")


def _setting(value) -> str:
    """A setting as a line: a mapping as key: value pairs, long lists shortened, numbers to 4 digits."""
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_setting(v)}" for k, v in value.items())
    if isinstance(value, (list, tuple)):
        shown = ", ".join(_setting(v) for v in value[:4])
        return f"[{shown}{', ...' if len(value) > 4 else ''}]"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def text(d: dict) -> str:
    """The description for a person to read."""
    s = d["shape"]
    b = d["bytes"]
    times = d["times"] or d["timesteps"]
    lines = [
        f"{d['path']}: {d['format']} version {d['format_version']} (written by cvr {d['cvr_version']})",
        f"  codec      {d['codec']}: {d['label']}",
    ]
    for key, value in d["settings"].items():
        lines.append(f"             {key}: {_setting(value)[:200]}")
    if d.get("choice") and d["choice"].get("candidates"):
        picked = ", ".join(f"{c['label']} {c['sample_psnr']:.2f} dB at {c['estimated_ratio']:.1f}:1"
                           for c in d["choice"]["candidates"])  # fmt: skip
        lines.append(f"  chosen by  {d['choice']['mode']} among: {picked}")
    lines += [
        "  variables  " + ", ".join(f"{n} ({u})" if u else n for n, u in d["units"].items()),
        f"  timesteps  {s['time']}: {', '.join(map(str, times[:6]))}{' ...' if s['time'] > 6 else ''}",
        f"  shape      (time, variable, z, y, x) = ({s['time']}, {s['variable']}, {s['z']}, {s['y']}, {s['x']})",
        "  coords     " + ", ".join(_axis(a, c) for a, c in d["coords"].items()),
        f"  bytes      {b['stored']:,} of {b['raw']:,} raw float32: {b['ratio_with_weights']:.2f}:1 "
        f"({b['ratio_without_weights']:.2f}:1 without the {b['weights']:,} bytes of weights)",
    ]
    if d["verified"]:
        v = d["verified"]
        psnr = "inf" if v["mean_psnr_db"] is None else f"{v['mean_psnr_db']:.2f}"
        lines.append(f"  verified   {v['volumes']} volumes decoded after writing: mean PSNR {psnr} dB, largest "
                     f"error {v['max_abs_error_normalised']:.3g} of the range")  # fmt: skip
    if d["error_bound"]:
        e = d["error_bound"]
        lines.append(f"  bound      {e['mode']} {e['max_abs_error']:g}, every voxel checked")
    declared = "; ".join(f"{n}: {declared_phrase(m)}" for n, m in d["declared_missing"].items())
    if d["nonfinite_restored"]:
        lines.append("  nonfinite  NaN and Inf of the source come back where they were" +
                     (f"; its missing values ({', '.join(f'{v:g}' for v in d['missing_value'])}) as NaN"
                      if d["missing_value"] else "") +
                     (f"; the voxels its files declare missing ({declared}) as NaN"
                      if d["declared_missing"] else ""))  # fmt: skip
    for name, s in d["suspected_missing_value"].items():  # cvr.ingest.suspected_missing
        lines.append(f"  check      {suspect_phrase(name, s)}: a mark of missing data? (input.missing_value)")
    if d["attrs"]:
        lines.append("  attrs      " + "; ".join(f"{k}: {v}" for k, v in list(d["attrs"].items())[:6])[:200])
    files = d["source_files"]
    if files:
        lines.append(f"  sources    {len(files)} files, e.g. {files[0]['file']} (sha256 {files[0]['sha256'][:12]}...)")
    return "\n".join(lines)


def info(path, as_json: bool = False) -> dict:
    d = describe(path)
    print(json.dumps(d, indent=2, default=str) if as_json else text(d))
    return d
