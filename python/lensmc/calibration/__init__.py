"""Calibration of shear measurements on simulations with known shear.

Catalogue matching to the input truth, star/galaxy separation metrics, and the shear-bias
analysis of the paper (Sect. 4 and App. E): m and c per component, their split into
measurement and selection terms, binned bias, and PSF leakage α (per patch, or across the
cells of a detector whose PSF varies); PSFEx and PIFF fits to simulated stars
(:mod:`.psf_fits`).
measurement and selection terms, binned bias, and PSF leakage α; the metacalibration
ensemble shear ⟨R⟩⁻¹⟨e⟩.
"""

from .bias import (
    MAGNITUDE_BINS,
    BiasSplit,
    LinearFit,
    PSFLeakage,
    ShearBias,
    bias_split,
    binned_shear_bias,
    fit_line,
    psf_leakage,
    shear_bias,
    sheared_ellipticity,
)
from .field_leakage import ObjectPSFLeakage, field_psf_leakage, object_psf_leakage
from .matching import MATCH_RADIUS, CatalogueMatch, match_catalogues
from .metacal import MetacalShear, metacal_shear, selection_response
from .selection import (
    STAR_GALAXY_THRESHOLD,
    ROCCurve,
    StarGalaxyMetrics,
    roc_curve,
    star_galaxy_metrics,
)

__all__ = [
    "MAGNITUDE_BINS",
    "MATCH_RADIUS",
    "STAR_GALAXY_THRESHOLD",
    "BiasSplit",
    "CatalogueMatch",
    "LinearFit",
    "MetacalShear",
    "ObjectPSFLeakage",
    "PSFLeakage",
    "ROCCurve",
    "ShearBias",
    "StarGalaxyMetrics",
    "bias_split",
    "binned_shear_bias",
    "field_psf_leakage",
    "fit_line",
    "match_catalogues",
    "metacal_shear",
    "object_psf_leakage",
    "psf_leakage",
    "roc_curve",
    "selection_response",
    "shear_bias",
    "sheared_ellipticity",
    "star_galaxy_metrics",
]
