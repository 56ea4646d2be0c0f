"""cvr's stores as xarray Datasets and Dask arrays, decoded lazily (``engine="cvr"``).

``xr.open_dataset("latent.zarr", engine="cvr")`` (or a packed ``.zip``) gives one variable
per simulation variable, dims (time, z, y, x), in original units, with the source's
coordinates, times (decoded by xarray's CF decoding) and attrs where the store has them
(:mod:`cvr.metadata`; else the timestep labels and the voxel spacing), and the store's
provenance and achieved quality in attrs. Nothing is decoded until values are asked for,
and then only the z-slices asked for: a selection of one timestep and a few slices decodes
those slices of that timestep.
With ``chunks={}`` (what :func:`open_dataset` passes) every variable is a Dask array of one
chunk per timestep, so reductions over time stream with bounded memory.

Registered under the ``xarray.backends`` entry point in pyproject.toml, as h5netcdf's and
cfgrib's are.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import xarray as xr
from xarray.backends import BackendArray, BackendEntrypoint
from xarray.core import indexing

from cvr import __version__
from cvr.formats.latent import LatentStore
from cvr.formats.stats import unit_to_original


def _store(path, device: str = "cpu") -> LatentStore:
    return LatentStore(Path(path), device=device)


class StoreVariable(BackendArray):
    """One variable of a store as a lazily indexed (T, Z, Y, X) float32 array."""

    def __init__(self, store: LatentStore, k: int, lock: threading.Lock):
        self.store, self.k, self.lock = store, k, lock  # one decode at a time per store; Dask's threads queue
        t, _, z, y, x = store.shape
        self.shape = (t, z, y, x)
        self.dtype = np.dtype("float32")

    def __getitem__(self, key):
        return indexing.explicit_indexing_adapter(key, self.shape, indexing.IndexingSupport.OUTER,
                                                  self._read)  # fmt: skip

    def _read(self, key: tuple) -> np.ndarray:
        picked = [np.arange(n)[k] for n, k in zip(self.shape, key, strict=True)]
        scalar = tuple(axis for axis, p in enumerate(picked) if np.ndim(p) == 0)
        picked = [np.atleast_1d(p) for p in picked]
        out = np.empty([p.size for p in picked], dtype=np.float32)
        with self.lock:
            for j, t in enumerate(picked[0]):
                out[j] = self._slices(int(t), picked[1])[:, picked[2]][:, :, picked[3]]
        return out.squeeze(axis=scalar) if scalar else out

    def _slices(self, t: int, zs: np.ndarray) -> np.ndarray:
        """Slices ``zs`` of timestep t in original units, NaN and Inf where the source had them:
        the whole volume through decode_volume (as `cvr decode`), else only those slices."""
        s, k = self.store, self.k
        if zs.size == self.shape[1] and np.array_equal(zs, np.arange(self.shape[1])):
            return s.decode_volume(t, k)
        values = unit_to_original(s.decode_slices(t, k, zs), s.vmin[k], s.vmax[k], s.span[k])
        return s.restore_slices(t, k, zs, values)


def dataset_attrs(store: LatentStore) -> dict:
    """What a scientist receiving the store wants to know about it, as flat attrs."""
    a = store.attrs
    b = a["bytes"]
    verified = a.get("verified") or {}
    eb = a.get("error_bound") or {}
    codec = {"name": store.method, "label": (a.get("codec") or {}).get("label", store.label)}
    out = {
        "title": f"decoded from {store.path.name} (cvr {a.get('cvr_version', '?')} store, format "
                 f"{a['format_version']})",
        "source": str(store.path),
        "cvr_format_version": a["format_version"],
        "cvr_codec": codec["name"],
        "cvr_codec_label": codec.get("label", codec["name"]),
        "compression_ratio": float(b["ratio_with_decoder"]),
        "compressed_bytes": int(b["total_bytes"]),
        "raw_bytes": int(b["raw_bytes"]),
        "Conventions": "CF-1.8",
    }
    if verified.get("mean_psnr") is not None:
        out["verified_mean_psnr_db"] = float(verified["mean_psnr"])
        out["verified_max_abs_error_normalised"] = float(verified["max_abs_error_normalised"])
    if eb:
        out["error_bound_mode"] = eb["mode"]
        out["error_bound_max_abs_error"] = float(eb["max_abs_error"])
    return out


#: xarray's decoder keywords, passed on to :func:`xarray.decode_cf` (cvr's values are decoded
#: float32 already: mask_and_scale and concat_characters change nothing; decode_times and
#: use_cftime decode the source's CF times where the store has them)
DECODERS = ("mask_and_scale", "decode_times", "concat_characters", "decode_coords", "use_cftime",
            "decode_timedelta")  # fmt: skip


def open_store_dataset(path, drop_variables=None, device: str = "cpu", **decoders):
    """The store at ``path`` as an xarray Dataset of lazily decoded variables, with the
    source's coordinates, times and attrs where the store has them (:mod:`cvr.metadata`)."""
    store = _store(path, device)
    z, y, x = store.shape[2:]
    lock = threading.Lock()
    drop = set(drop_variables or ())
    data = {name: indexing.LazilyIndexedArray(StoreVariable(store, i, lock))
            for i, name in enumerate(store.variables) if name not in drop}  # fmt: skip
    ds = store_dataset(store, data, encoding={"preferred_chunks": {"time": 1, "z": z, "y": y, "x": x}})
    return xr.decode_cf(ds, **{k: v for k, v in decoders.items() if k in DECODERS and v is not None})


def store_dataset(store: LatentStore, data: dict, steps=None, encoding: dict | None = None) -> xr.Dataset:
    """The Dataset of ``data`` (each variable's (T, Z, Y, X) values by name, of timesteps
    ``steps``, all by default) with the store's coordinates, times and attrs, times not yet
    decoded (CF numbers with their units, for :func:`xarray.decode_cf`)."""
    from cvr.metadata import grid

    meta = store.metadata
    steps = list(range(store.shape[0])) if steps is None else list(steps)
    axes = grid(meta, store.shape[2:], store.attrs.get("spacing", [1.0, 1.0, 1.0]))
    coords = {axis: (axis, axes[axis]["values"], {"long_name": axis, "axis": axis.upper(), **axes[axis]["attrs"]})
              for axis in "zyx"}  # fmt: skip
    labels = np.array([str(store.timesteps[t]) for t in steps])
    time = meta.get("time")
    if time:  # the source's times, as its files hold them (CF units and calendar): decode_cf decodes them
        coords["time"] = ("time", np.asarray(time["values"])[steps], {"axis": "T", **time["attrs"]})
        coords["timestep_label"] = ("time", labels, {"long_name": "timestep label"})
    else:
        coords["time"] = ("time", labels, {"long_name": "timestep label"})
    variables = {}
    for name, values in data.items():
        attrs = {"long_name": name, **meta.get("variables", {}).get(name, {})}
        variables[name] = xr.Variable(("time", "z", "y", "x"), values, attrs=attrs, encoding=dict(encoding or {}))
    return xr.Dataset(variables, coords=coords, attrs=global_attrs(store))


def global_attrs(store: LatentStore) -> dict:
    """The source's global attrs, then cvr's (:func:`dataset_attrs`); the source's title and
    history are kept, cvr's decode appended to the history."""
    source = dict(store.metadata.get("global", {}))
    ours = dataset_attrs(store)
    history = f"decoded by cvr {__version__} from {store.path.name}"
    out = {**source, **{k: v for k, v in ours.items() if k not in source or k.startswith(("cvr_", "compress"))}}
    out["history"] = f"{source['history']}\n{history}" if source.get("history") else history
    out["Conventions"] = "CF-1.8"
    return out


def _is_store(path) -> bool:
    try:
        from cvr.integrity import open_group

        return open_group(Path(path), check=False).attrs.get("format") == "cvr-latent"
    except Exception:
        return False


class CvrBackendEntrypoint(BackendEntrypoint):
    """``xr.open_dataset(path, engine="cvr")``: a cvr latent store (folder or packed zip)."""

    description = "cvr compressed volume stores (latent.zarr), decoded lazily"
    url = "https://github.com/cvr/cvr/blob/main/docs/formats.md"
    open_dataset_parameters = ("filename_or_obj", "drop_variables", *DECODERS)

    def open_dataset(self, filename_or_obj, *, drop_variables=None, mask_and_scale=None, decode_times=None,
                     concat_characters=None, decode_coords=None, use_cftime=None, decode_timedelta=None):  # fmt: skip
        """xarray's decoder keywords as :data:`DECODERS` says; a missing store is a FileNotFoundError,
        one cvr cannot read a ValueError (:mod:`cvr.errors`), each with its one sentence."""
        return open_store_dataset(filename_or_obj, drop_variables, mask_and_scale=mask_and_scale,
                                  decode_times=decode_times, concat_characters=concat_characters,
                                  decode_coords=decode_coords, use_cftime=use_cftime,
                                  decode_timedelta=decode_timedelta)  # fmt: skip

    def guess_can_open(self, filename_or_obj) -> bool:
        if not isinstance(filename_or_obj, (str, Path)):
            return False
        return Path(filename_or_obj).suffix in (".zarr", ".zip") and _is_store(filename_or_obj)


def open_dataset(path, chunks: dict | None = None):
    """The store as a Dask-backed xarray Dataset (one chunk per timestep unless ``chunks`` says)."""
    return xr.open_dataset(path, engine=CvrBackendEntrypoint, chunks={} if chunks is None else chunks)


def open_array(path):
    """The store as a Dask array (T, K, Z, Y, X) float32 in original units, one chunk per (t, k)."""
    import dask.array as da

    ds = open_dataset(path)
    return da.stack([ds[name].data for name in ds.data_vars], axis=1)
