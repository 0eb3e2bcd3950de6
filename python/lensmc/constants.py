"""Values shared by the simulation and the measurement pipeline, defined once."""

from typing import Tuple

#: Stamp sides (native pixels) that objects are rendered and measured on: the paper's model
#: sizes, 3.2" to 38.4" at 0.1" per pixel.
STAMP_SIZES: Tuple[int, ...] = (32, 48, 64, 96, 128, 192, 256, 384)
#: Arcseconds per radian.
ARCSEC_PER_RADIAN: float = 180.0 / 3.141592653589793 * 3600.0
