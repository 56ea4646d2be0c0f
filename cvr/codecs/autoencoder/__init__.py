"""The paper's autoencoder (Jain et al., Table 1) as a store codec: see :mod:`.encoder`.

The encoder and the reader are imported on first use (PEP 562): reading a store imports the
reader alone (:data:`cvr.codecs.abc.READERS`).
"""

from __future__ import annotations

import importlib

_WHERE = {"AutoencoderCodec": "encoder", "AutoencoderStore": "reader"}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
