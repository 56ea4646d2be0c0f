"""Codecs compared against the autoencoder, behind one interface."""

from cvr.codecs.base import Codec
from cvr.codecs.wavelet import WaveletCodec

__all__ = ["Codec", "WaveletCodec"]
