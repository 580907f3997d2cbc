"""The MANO-18 size limits and `MANOLoadError`, shared by the loader (io.py: both formats, MANO-2,
MANO-17..21) and the .pkl record decoder (_pickle.py, MANO-3, MANO-19); both are re-exported by
`deformer_ref.mano.io` (and the error by `deformer_ref.mano`): import them from there.
"""

from __future__ import annotations

# MANO-18: limits. The largest array of a MANO file is posedirs (778 x 3 x 135 = 315,090 values,
# 2.5 MB) or hands_coeffs (1554 x 45); the release pkl is ~4 MB.
MAX_FILE_BYTES = 64 * 2**20
MAX_ARRAY_ELEMENTS = 2**21  # per array (16 MB as float64)
MAX_TOTAL_ELEMENTS = 2**23  # per file, every array counted
_MAX_DEPTH = 8  # nesting of chumpy records (Select of Ch of ...)
MAX_PICKLE_OPS = 2**20  # the release pkl has a few hundred opcodes


class MANOLoadError(ValueError):
    """A MANO file could not be read or was refused (names the file and the field)."""
