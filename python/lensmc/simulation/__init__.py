"""Simulated Euclid-VIS-like exposures with known shear, for calibration (paper Sect. 3).

A run draws a parametric population of bulge+disc galaxies and stars, applies one constant
shear per patch, makes rotated clones for shape-noise cancellation, renders every object
with our renderer (or GalSim) through a diffraction PSF (optionally with optical
aberrations that vary across the detector) or the user's PSF on dithered,
digitised, noisy exposures, and writes FITS images, weight maps, PSF files and a truth
catalogue.

Examples
--------
>>> from lensmc.simulation import SimulationConfig, simulate_field
>>> config = SimulationConfig()
>>> config.layout.kind = "random"
>>> config.layout.n_galaxies = 300
>>> result = simulate_field(config, "sims", seed=1)      # doctest: +SKIP
>>> result.truth["G1", "G2", "E1_SHEARED", "MAG"][:3]     # doctest: +SKIP

From the shell: ``lensmc simulate --output sims --layout random --galaxies 300 --seed 1``.
"""

from .config import (
    GalaxyModelConfig,
    InstrumentConfig,
    LayoutConfig,
    PopulationConfig,
    PSFConfig,
    ShearConfig,
    SimulationConfig,
)
from .field import ExposureFiles, SimulationResult, simulate_field
from .noise import background_variance_adu
from .population import Sources, draw_sources, flux_to_magnitude, magnitude_to_flux
from .psf_field import PSFField, write_psf_grid
from .psf_models import PSFImage, adaptive_ellipticity, diffraction_psf, load_psf
from .shear import rotate_ellipticity, shear_ellipticity, sheared_size

__all__ = [
    "ExposureFiles",
    "GalaxyModelConfig",
    "InstrumentConfig",
    "LayoutConfig",
    "PSFConfig",
    "PSFField",
    "PSFImage",
    "PopulationConfig",
    "ShearConfig",
    "SimulationConfig",
    "SimulationResult",
    "Sources",
    "adaptive_ellipticity",
    "background_variance_adu",
    "diffraction_psf",
    "draw_sources",
    "flux_to_magnitude",
    "load_psf",
    "magnitude_to_flux",
    "rotate_ellipticity",
    "shear_ellipticity",
    "sheared_size",
    "simulate_field",
    "write_psf_grid",
]
