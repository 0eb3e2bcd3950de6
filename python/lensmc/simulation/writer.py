"""FITS output of a simulation: exposures, weight maps, PSFs and the truth catalogue.

Header keys of an exposure (primary HDU, int32 image in ADU, TAN WCS):

========  ==================================================================
GAIN      e-/ADU
EXPTIME   exposure time, s
MAGZP     AB magnitude zero point of 1 e-/s (also ZP)
BIAS      bias level in ADU, to subtract first
SKY       expected sky + dark level above the bias, ADU
SKYRATE   sky background rate, e-/s/pixel
DARK      dark current, e-/s/pixel
RDNOISE   read noise, e-
PIXSCALE  arcsec/pixel
DITHX/Y   dither of this exposure, pixels (included in CRPIX)
PSFFILE   the PSF file of this exposure (same directory)
PATCH     patch number
CLONE     clone number within the patch
EXPNUM    exposure number within the clone
SEED      the run's seed
========  ==================================================================

So e-/s = (ADU - BIAS - SKY) × GAIN / EXPTIME and m = -2.5 log10(e-/s) + MAGZP. Weight maps
(float32) hold the inverse background variance in ADU^-2 with the same WCS.

PSF files (primary HDU, float64): the oversampled image, normalised to sum 1, without the
pixel response, odd-sized and centred on its central pixel, with

========  ==================================================================
OVERSAMP  integer oversampling factor relative to the native pixels
PSFCENTR  'CENTRAL PIXEL': the PSF centre is the central pixel
PSFCX/CY  that centre in 0-based pixel coordinates of the oversampled image
PIXSCALE  native pixel scale, arcsec (PSFSCALE: the oversampled one)
PSF_E1/2  adaptive-moment ellipticity (a-b)/(a+b) in the pixel frame
PSFMODEL  'DIFFRACTION' (built-in, then MODEL_E1/2, the applied isophote
          ellipticity, and the aperture keys), 'OPTICAL' (the same, with aberrations
          varying across the field: this is the PSF at the detector centre) or 'FILE'
          (then SOURCE)
PIXRESP   F: the pixel response is not included (T would mean it is, and the
          measurement would not apply it again)
========  ==================================================================
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Union

import numpy as np
import numpy.typing as npt
from astropy.io import fits
from astropy.table import Table

from .. import __version__
from .config import InstrumentConfig, PSFConfig
from .psf_models import PSFImage

#: A file path.
FilePath = Union[str, "os.PathLike[str]"]

__all__ = ["write_exposure", "write_weight", "write_psf", "write_truth"]


def _common(header: Any, instrument: InstrumentConfig) -> None:
    header["PIXSCALE"] = (instrument.pixel_scale, "arcsec/pixel")
    header["ORIGIN"] = (f"lensmc {__version__}", "simulated by lensmc.simulation")


def write_exposure(path: FilePath, adu: npt.NDArray[np.int32], wcs: Any,
                   instrument: InstrumentConfig, bias: float, sky: float,
                   info: Mapping[str, Any]) -> None:
    """Write an exposure.

    Parameters
    ----------
    path : path-like
    adu : numpy.ndarray of int32
    wcs : astropy.wcs.WCS
    instrument : InstrumentConfig
    bias, sky : float
        BIAS and SKY levels, ADU.
    info : dict
        Further keys (PATCH, CLONE, EXPNUM, DITHX, DITHY, PSFFILE, SEED) as values or
        (value, comment).
    """
    header = wcs.to_header()
    header["BUNIT"] = ("ADU", "digitised counts")
    header["GAIN"] = (instrument.gain, "e-/ADU")
    header["EXPTIME"] = (instrument.exposure_time, "s")
    header["MAGZP"] = (instrument.zero_point, "AB mag of 1 e-/s")
    header["ZP"] = (instrument.zero_point, "same as MAGZP")
    header["BIAS"] = (bias, "bias level, ADU")
    header["SKY"] = (sky, "sky + dark level above bias, ADU")
    header["SKYRATE"] = (instrument.sky_rate, "sky background, e-/s/pixel")
    header["DARK"] = (instrument.dark_rate, "dark current, e-/s/pixel")
    header["RDNOISE"] = (instrument.read_noise, "read noise, e-")
    _common(header, instrument)
    header.update(info)
    fits.PrimaryHDU(adu, header=header).writeto(path, overwrite=True)


def write_weight(path: FilePath, weight: npt.NDArray[np.float64], wcs: Any,
                 instrument: InstrumentConfig, info: Mapping[str, Any]) -> None:
    """Write a weight map (inverse background variance, ADU^-2) with `info` keys."""
    header = wcs.to_header()
    header["BUNIT"] = ("ADU-2", "inverse variance of the background")
    _common(header, instrument)
    header.update(info)
    fits.PrimaryHDU(weight.astype("float32"), header=header).writeto(path, overwrite=True)


def write_psf(path: FilePath, psf: PSFImage, instrument: InstrumentConfig, psf_config: PSFConfig,
              patch: int) -> None:
    """Write a PSFImage with the keys in the module notes."""
    header = fits.Header()
    centre = psf.image.shape[0] // 2
    header["OVERSAMP"] = (psf.oversampling, "oversampling factor")
    header["PSFCENTR"] = ("CENTRAL PIXEL", "odd-sized, centred on the central pixel")
    header["PSFCX"] = (centre, "centre, 0-based column of the oversampled image")
    header["PSFCY"] = (centre, "centre, 0-based row of the oversampled image")
    header["PSFSCALE"] = (instrument.pixel_scale / psf.oversampling, "arcsec/oversampled pixel")
    header["PSF_E1"] = (psf.e1, "adaptive-moment (a-b)/(a+b), pixel frame")
    header["PSF_E2"] = (psf.e2, "adaptive-moment (a-b)/(a+b), pixel frame")
    header["PIXRESP"] = (False, "pixel response included in the image")
    header["NORM"] = (1.0, "sum of the image")
    header["PSFMODEL"] = (psf.model.upper(), "built-in DIFFRACTION/OPTICAL model or FILE")
    if psf.model in ("diffraction", "optical"):
        header["MODEL_E1"] = (psf.model_e1, "applied isophote ellipticity")
        header["MODEL_E2"] = (psf.model_e2, "applied isophote ellipticity")
        header["LAMMIN"] = (psf_config.wavelengths[0], "band, nm")
        header["LAMMAX"] = (psf_config.wavelengths[1], "band, nm")
        header["NLAM"] = (psf_config.n_wavelengths, "wavelengths averaged")
        header["DIAMETER"] = (psf_config.diameter, "aperture, m")
        header["OBSCUR"] = (psf_config.obscuration, "central obscuration / diameter")
        header["NSPIDER"] = (psf_config.n_spiders, "spider vanes")
        header["SPIDERW"] = (psf_config.spider_width, "vane width, m")
    else:
        header["SOURCE"] = (psf.source, "user PSF file")
    header["PATCH"] = patch
    _common(header, instrument)
    fits.PrimaryHDU(psf.image, header=header).writeto(path, overwrite=True)


def write_truth(path: FilePath, table: Table) -> None:
    """Write the truth catalogue as a FITS binary table."""
    table.write(path, format="fits", overwrite=True)
