"""lensmc: weak-lensing shear measurement by forward modelling.

PSF-convolved bulge+disc galaxy models are rendered in Fourier space by a C++ core; this
package is the Python interface to it.
"""

from ._core import __version__
from .errors import InvalidArgumentError, LensMCError, PSFNormalisationWarning
from .measure import FLAGS_VERSION, MEASUREMENT_FLAGS, Exposure, MeasureConfig, measure_group
from .rendering import MODEL_PRESETS, GalaxyRenderer, PSFConvolver, TemplateBank

__all__ = [
    "__version__",
    "Exposure",
    "FLAGS_VERSION",
    "MEASUREMENT_FLAGS",
    "MeasureConfig",
    "measure_group",
    "GalaxyRenderer",
    "InvalidArgumentError",
    "LensMCError",
    "PSFConvolver",
    "PSFNormalisationWarning",
    "TemplateBank",
    "MODEL_PRESETS",
]
