"""A trained model on disk (``model.pt``) and the model's input built from raw.zarr's data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cvr.errors import CvrError
from cvr.formats.stats import to_unit
from cvr.models import build_model
from cvr.slices import model_input


def group_input(volumes, variables: list[int], vmin, span, multiple: int) -> np.ndarray:
    """(Z, Y, X) volumes indexed by variable to the padded model input (Z, V, Yp, Xp) of a group."""
    return model_input([to_unit(volumes[v], vmin[v], span[v]) for v in variables], multiple)


def load_group(data, t: int, variables: list[int], vmin, span, multiple: int) -> np.ndarray:
    """The padded model input (Z, V, Yp, Xp) of timestep t for a group, read from raw.zarr."""
    if len(variables) == 1:  # one variable: read only its volume
        return group_input({variables[0]: data[t, variables[0]]}, variables, vmin, span, multiple)
    return group_input(np.asarray(data[t]), variables, vmin, span, multiple)


def load_model(path: str | Path, device: torch.device | str = "cpu"):
    """The trained model of ``model.pt``, in eval mode, on ``device``."""
    path = Path(path)
    if not path.is_file():
        raise CvrError(f"{path}: trained model not found; run `cvr train` first.")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a damaged file
        raise CvrError(f"{path}: not a readable cvr model ({type(e).__name__}).") from None
    model = build_model(**saved["model_config"])
    model.load_state_dict(saved["state_dict"])
    return model.to(device).eval(), saved
