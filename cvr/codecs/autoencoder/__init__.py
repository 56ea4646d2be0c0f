"""The paper's autoencoder (Jain et al., Table 1) as a store codec: see :mod:`.encoder`."""

from cvr.codecs.autoencoder.encoder import AutoencoderCodec
from cvr.codecs.autoencoder.reader import AutoencoderStore

__all__ = ["AutoencoderCodec", "AutoencoderStore"]
