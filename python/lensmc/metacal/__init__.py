"""Metacalibration: each object's shear response measured from its own pixels.

Sheldon & Huff (2017), Huff & Mandelbaum (2017). Every stamp is deconvolved by its PSF,
sheared by ±δ along each component, reconvolved by a slightly larger round PSF Γ and
measured again with the same model fit; the finite differences give the response matrix R
of each object (:func:`metacal_group`), and an ensemble's shear is ⟨e⟩ / ⟨R⟩
(:func:`lensmc.calibration.metacal_shear`). Model bias and noise bias cancel to first order
whatever the galaxies look like. The image operations use GalSim (an optional dependency,
imported when used). A PSF that cannot be deconvolved stably (aliased beyond repair, or
not smaller than Γ) gives no response and a reason (:mod:`.reconvolution`).
"""

from .images import SHEAR_TYPES, StampGeometry, metacal_images, pixel_frame_psf, psf_profile
from .reconvolution import MetacalConfig, Reconvolution, choose_reconvolution, psf_band_limit
from .response import (MetacalResult, MetacalStamp, MetacalVersions, metacal_fit, metacal_group,
                       metacal_versions, response_matrix, version_selections)

__all__ = ["SHEAR_TYPES", "MetacalConfig", "MetacalResult", "MetacalStamp", "Reconvolution",
           "MetacalVersions", "StampGeometry", "choose_reconvolution", "metacal_fit",
           "metacal_group", "metacal_images", "metacal_versions",
           "pixel_frame_psf", "psf_band_limit", "psf_profile", "response_matrix",
           "version_selections"]
