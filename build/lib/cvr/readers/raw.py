"""Raw binary files, as SDRBench and many simulation codes write them (``.f32``, ``.dat``, ...).

The file holds nothing but values: ``input.raw`` gives their dtype, byte order, the array's
shape (in the order of ``input.axis_order``, slowest axis first, i.e. C order) and an
optional header to skip.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cvr.errors import CvrError
from cvr.readers import register
from cvr.readers.base import ArrayInfo, Index, Reader


@register
class RawReader(Reader):
    name = "raw"
    extensions = (".f32", ".f64", ".raw", ".bin", ".dat", ".d64")

    def __init__(self, options: dict):
        super().__init__(options)
        raw = options["raw"]
        if not raw["shape"]:
            raise CvrError("config key input.raw.shape is empty; a raw file does not say its shape.")
        order = {"little": "<", "big": ">"}[raw["byte_order"]]
        self.dtype = np.dtype(raw["dtype"]).newbyteorder(order)
        self.shape = tuple(int(s) for s in raw["shape"])
        self.offset = int(raw["header_bytes"])

    def _check_size(self, path: Path) -> None:
        try:
            size = path.stat().st_size
        except OSError as e:
            raise CvrError(f"{path}: cannot read the file ({e.strerror}).") from None
        need = self.offset + int(np.prod(self.shape)) * self.dtype.itemsize
        if size != need:
            dims = "x".join(str(s) for s in self.shape)
            raise CvrError(
                f"{path}: holds {size} bytes but shape {dims} of {self.dtype.name} "
                f"(plus {self.offset} header bytes) needs {need}; check input.raw.shape and dtype."
            )

    def arrays(self, path: Path) -> dict[str | None, ArrayInfo]:
        self._check_size(path)
        return {None: (self.shape, self.dtype)}

    def read(self, path: Path, key: str | None, index: Index) -> np.ndarray:
        self._check_size(path)
        mm = np.memmap(path, dtype=self.dtype, mode="r", offset=self.offset, shape=self.shape)
        try:
            return np.array(mm[index]).astype(self.dtype.newbyteorder("="), copy=False)
        finally:
            del mm

    def provenance(self) -> dict:
        return {"dtype": self.dtype.str, "shape": list(self.shape), "header_bytes": self.offset}
