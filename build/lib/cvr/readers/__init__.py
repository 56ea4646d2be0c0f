"""Readers of simulation output, one module per format, behind one small interface.

A reader knows how to list the arrays in a file (``keys``), give an array's shape and dtype
without reading it (``info``), and read part of it (``read``). Everything else (which file is
which timestep, which array is which variable, axis order, checks, writing the store) is
:mod:`cvr.ingest`'s, so every format gets the same checks and the same store.
"""

from __future__ import annotations

from pathlib import Path

from cvr.errors import CvrError
from cvr.readers.base import Reader

_REGISTRY: dict[str, type[Reader]] = {}


def register(cls: type[Reader]) -> type[Reader]:
    _REGISTRY[cls.name] = cls
    return cls


def formats() -> list[str]:
    return sorted(_REGISTRY)


def reader_class(name: str) -> type[Reader]:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise CvrError(f"unknown input format {name!r}; cvr reads {', '.join(formats())}.") from None


def detect_format(path: str | Path) -> str:
    """The format of ``path`` from its extension (``input.format: auto``)."""
    name = Path(path).name.lower()
    for fmt, cls in sorted(_REGISTRY.items()):
        if any(name.endswith(ext) for ext in cls.extensions):
            return fmt
    raise CvrError(
        f"{path}: cannot tell the format from the file name; set input.format to one of {', '.join(formats())}."
    )


# import for their @register side effect
from cvr.readers import hdf5, netcdf, npy, raw, zarr  # noqa: E402, F401
