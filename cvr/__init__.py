"""cvr: compressed volume rendering of multivariate, time-varying simulation volumes.

After S. Jain, W. Griffin, A. Godil, J. W. Bullard, J. Terrill and A. Varshney,
"Compressed Volume Rendering using Deep Learning".
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    """``cvr.open_dataset`` and ``cvr.open_array`` (cvr.xarray_backend), imported when first used."""
    if name in ("open_dataset", "open_array"):
        from cvr import xarray_backend

        return getattr(xarray_backend, name)
    raise AttributeError(f"module 'cvr' has no attribute {name!r}")
