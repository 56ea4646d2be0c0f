"""The on-disk formats, one owner module each: ``raw`` (raw.zarr), ``latent`` (latent.zarr),
``stats`` (stats.json). Nothing else opens them raw; docs/formats.md is their spec."""
