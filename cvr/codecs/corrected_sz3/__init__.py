"""SZ3 with a learned correction as a store codec: see :mod:`.encoder`."""

from cvr.codecs.corrected_sz3.encoder import CorrectedSZ3Codec
from cvr.codecs.corrected_sz3.reader import CorrectedSZ3Store, sz3_array_name

__all__ = ["CorrectedSZ3Codec", "CorrectedSZ3Store", "sz3_array_name"]
