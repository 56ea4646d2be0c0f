"""The autoencoder's reader: latents (float32 or quantized) through the stored decoder's weights.

``LatentStore(path)`` gives an :class:`AutoencoderStore` for a store of this codec (through the
registry, :mod:`cvr.codecs.abc`); the container's checks and what every reader shares (the
layout, the mask, progressive decoding) are in :class:`cvr.formats.latent.LatentStore`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cvr import error_bound
from cvr import quantize as quantize_mod
from cvr.device import resolve_device, resolve_precision
from cvr.errors import CvrError, StoreError
from cvr.formats.latent import AUTOENCODER_CODEC, AUTOENCODER_LABEL, LatentStore
from cvr.formats.stats import to_unit, unit_to_original
from cvr.integrity import read
from cvr.models import build_model
from cvr.models.fold import for_inference
from cvr.slices import group_of, groups, padding, predict_slices, predict_volume


class AutoencoderStore(LatentStore):
    """A store of the autoencoder's latents (``latent``), its decoder's weights (``decoder/``)
    and, in error-bounded mode, the quantized residuals (``residual``, ``outliers/``)."""

    method = AUTOENCODER_CODEC
    label = AUTOENCODER_LABEL
    ARRAYS = ("latent", "decoder/", "residual", "outliers/")

    def settings(self) -> dict:
        """What ``cvr info`` says of the codec's settings."""
        return {"model": self.attrs.get("model"), "latent": self.attrs["bytes"].get("latent_format"),
                "quantization": self.attrs.get("quantization")}  # fmt: skip

    def codec_line(self) -> str:
        """The report's line on the codec."""
        return f"autoencoder, model {self.attrs['model']['preset']}"

    def __init__(self, path: str | Path, device: str = "auto", precision: str | None = None,
                 nonfinite: str = "restore"):  # fmt: skip
        """``precision``: fp32 (an autoencoder's default), bf16, or auto (bf16 where the device
        has fast bf16, a corrected-SZ3 store's default).

        bf16 decodes the paper's model about 4x faster on a CPU with AMX and cost 0.004 dB
        on the default run; an error-bounded store always decodes in fp32, the precision
        its residuals were computed against.

        ``nonfinite``: where the source had NaN or Inf (a store of data ingested with
        ``input.nonfinite: fill``), ``restore`` puts them back in original units; ``fill``
        gives the decoded stand-in, as metrics and rendering compare and draw.
        """
        attrs = self._open(path, nonfinite)
        precision = precision or "fp32"
        self.device = resolve_device(device)
        try:
            model = self._read_attrs(attrs)
            state = self._check_arrays(model)
        except CvrError:
            raise
        except Exception as e:  # attrs of the wrong shape or type, in a store before seals
            raise StoreError(f"{self.path}: the store's attributes are damaged ({type(e).__name__}: {e}).") from None
        self.autocast = resolve_precision(precision, self.device) if self.bounds is None else torch.float32
        model.decoder.load_state_dict(state)
        # the decoder rewritten for inference (cvr.models.fold), as the encoder judged it
        self.decoder = for_inference(model.decoder.to(self.device).eval())

    def _read_attrs(self, attrs: dict):
        """What decoding needs from the attrs, each checked for type and size; the model."""
        self._read_layout(attrs)
        q = attrs.get("quantization")
        self.steps = None if not q else np.array(q["steps"], dtype=np.float32)
        model = build_model(**attrs["model"])
        self.joint = model.channels > 1
        return model

    def _check_arrays(self, model) -> dict:
        """Every array the format requires, with the shape and type the attrs imply; the weights."""
        t, k, z, y, x = self.shape
        f, c = model.downsample, model.latent_channels
        pad = padding(y, x, f)
        n_groups = len(groups(k, self.joint))
        latent_dtype = np.dtype("float32" if self.steps is None else self.attrs["quantization"]["dtype"])
        wanted = {"latent": ((t, n_groups, z, c, (y + pad[0]) // f, (x + pad[1]) // f), latent_dtype)}
        if self.bounds is not None:
            wanted["residual"] = ((t, k, z, y, x), np.dtype("int16"))
        if self.masked:
            wanted["mask"] = ((t, k, z, y, x), np.dtype("uint8"))
        self._check_shapes(wanted)
        self.latent = self.group["latent"]
        self.mask = self.group["mask"] if self.masked else None
        weights = self._read_weights("decoder", model.decoder.state_dict())
        return {name: torch.from_numpy(values) for name, values in weights.items()}

    def _precision(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast == torch.bfloat16)

    def _latents(self, t: int, k: int, z) -> np.ndarray:
        """The latents of the slices z of variable k's group (one decode gives all its variables)."""
        g = group_of(k, self.joint)[0]

        def load():
            codes = read(self.latent, (t, g, 0, 0, 0, 0), (t, g), str(self.path), self.sealed)
            return codes if self.steps is None else quantize_mod.dequantize(codes, self.steps)

        return self._chunk("latent", (t, g), load)[z]

    def _correct(self, t: int, k: int, z: slice | list | np.ndarray, prediction: np.ndarray) -> np.ndarray:
        """Error-bounded stores: the prediction (original units) plus the quantized residual."""

        def load():
            codes = read(self.group["residual"], (t, k, 0, 0, 0), (t, k), str(self.path), self.sealed)
            exact = np.zeros(0, np.float32)
            if f"{t}_{k}" in self.group["outliers"]:
                exact = read(self.group["outliers"][f"{t}_{k}"], (0,), ..., str(self.path), self.sealed)
            # the exact values are in C order over the volume: where each slice's begin
            per_slice = (codes == error_bound.ESCAPE).sum(axis=(1, 2))
            return codes, exact, np.concatenate([[0], np.cumsum(per_slice)])

        codes_all, exact_all, offsets = self._chunk("residual", (t, k), load)
        chosen = np.arange(codes_all.shape[0])[z]
        exact = (np.concatenate([exact_all[offsets[i] : offsets[i + 1]] for i in chosen]) if exact_all.size
                 else exact_all)  # fmt: skip
        return error_bound.reconstruct(prediction, codes_all[z], error_bound.step_of(float(self.bounds[k])), exact)

    def decode_slices(self, t: int, k: int, z: slice | list | np.ndarray) -> np.ndarray:
        """Slices ``z`` of variable k at timestep t as (n, Y, X) in [0, 1]."""
        _, _, _, y, x = self.shape
        with self._precision():
            unit = predict_slices(self.decoder, self._latents(t, k, z), self.device, y, x)
        unit = unit[:, group_of(k, self.joint)[1]]
        if self.bounds is None:
            return unit
        orig = self._correct(t, k, z, unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k]))
        return to_unit(orig, self.vmin[k], self.span[k])

    def decode_volume(self, t: int, k: int, units: str = "original", batch: int = 16) -> np.ndarray:
        """The (Z, Y, X) volume of variable k at timestep t, decoded ``batch`` slices at a time."""
        t, k = self.timestep_index(t), self.variable_index(k)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, k, slice(None)), self.device, y, x, batch,
                                  channel=group_of(k, self.joint)[1])  # fmt: skip
        return self._finish(t, k, unit, units)

    def _finish(self, t: int, k: int, unit: np.ndarray, units: str) -> np.ndarray:
        """A decoded (Z, Y, X) volume in [0, 1] to ``units``, its residual added where bounded."""
        if self.bounds is None and units == "unit":
            return unit
        orig = unit_to_original(unit, self.vmin[k], self.vmax[k], self.span[k])
        if self.bounds is not None:
            orig = self._correct(t, k, slice(None), orig)
        return self._in_units(t, k, orig, units)

    def decode_timestep(self, t: int, units: str = "original") -> np.ndarray:
        """(K, Z, Y, X) of timestep t; jointly coded variables come from one pass of the decoder."""
        if not self.joint:
            return np.stack([self.decode_volume(t, k, units) for k in range(self.shape[1])])
        t = self.timestep_index(t)
        y, x = self.shape[3:]
        with self._precision():
            unit = predict_volume(self.decoder, self._latents(t, 0, slice(None)), self.device, y, x)
        return np.stack([self._finish(t, k, np.ascontiguousarray(unit[:, k]), units) for k in range(self.shape[1])])
