"""Readers of simulation output, one module per format, behind one small interface.

A reader knows how to list the arrays in a file with their shape and dtype, without reading
them (``arrays``), and read part of one (``read``). Everything else (which file is which
timestep, which array is which variable, axis order, checks) is :mod:`cvr.inputs`'s, so
every format gets the same checks and the same store.
"""

from __future__ import annotations

from pathlib import Path

from cvr.errors import CvrError
from cvr.readers.base import Reader

_REGISTRY: dict[str, type[Reader]] = {}


def register(cls: type[Reader]) -> type[Reader]:
    """Class decorator: the reader of ``cls.name``; one reader a name, as the model registry."""
    if cls.name in _REGISTRY:
        raise ValueError(f"a reader named {cls.name!r} is registered already")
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
