"""The one interface every compared method implements."""

from __future__ import annotations

import abc

import numpy as np


class Codec(abc.ABC):
    """Compress a normalised float32 volume (Z, Y, X) in [0, 1] to bytes, and back.

    ``len(compress(...))`` is the size that is compared: it counts everything
    ``decompress`` needs.
    """

    name: str

    @abc.abstractmethod
    def compress(self, volume: np.ndarray, budget_bytes: int) -> bytes:
        """The best encoding of ``volume`` that fits in ``budget_bytes``."""

    @abc.abstractmethod
    def decompress(self, blob: bytes) -> np.ndarray:
        """The (Z, Y, X) float32 volume back from ``blob``."""
