"""PSF models fitted to the stars of a simulated exposure, with PSFEx and with PIFF, and their
residuals against the truth.

This is the survey's path, run on a simulation so that the PSF-model error can be
measured: detect the sources with Source Extractor, keep the detections that are stars
(here by matching to the truth catalogue's stars, so that star/galaxy separation is not
what is measured), and fit

* PSFEx (Debian's ``source-extractor`` and ``psfex`` executables) on the Source Extractor
  catalogue of those stars: a pixel basis whose coefficients are a polynomial of the
  position (``PSFVAR_DEGREES``), the effective (pixel-convolved) PSF;
* PIFF (the ``piff`` package) on stamps around the same stars: a pixel-grid model whose
  pixels are a polynomial of the position.

Both write the survey's own file formats, which the measurement reads with
:func:`~lensmc.pipeline.psf_models.load_psf_model`. :func:`psf_residuals` compares a model
with the truth at given positions in size and ellipticity (adaptive moments of the
oversampled images; a model without the pixel is compared after convolving it with the
pixel, as the effective PSF), or, with ``native=True``, of the native-pixel images of a
point source that a measurement sees.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
from pathlib import Path
from typing import Any, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.io import fits
from astropy.table import Table

from .._arrays import FloatArray
from ..errors import InvalidArgumentError

__all__ = ["detect_stars", "fit_psfex", "fit_piff", "psf_residuals"]

FilePath = Union[str, "os.PathLike[str]"]

#: Source Extractor parameters PSFEx needs (VIGNET: the stamps it fits).
_SEX_PARAMETERS = ("NUMBER", "X_IMAGE", "Y_IMAGE", "XWIN_IMAGE", "YWIN_IMAGE", "FLUX_APER(1)",
                   "FLUXERR_APER(1)", "FLUX_RADIUS", "ELONGATION", "FLAGS", "SNR_WIN",
                   "VIGNET({n},{n})")


def _run(command: Sequence[str], folder: Path) -> None:
    if shutil.which(command[0]) is None:
        raise InvalidArgumentError(f"{command[0]}: not installed (Debian's source-extractor "
                                   f"and psfex packages)")
    done = subprocess.run(list(command), cwd=folder, capture_output=True, text=True,
                          timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr[-2000:]}")


def detect_stars(image: FilePath, star_x: npt.ArrayLike, star_y: npt.ArrayLike,
                 folder: FilePath, vignet: int = 31, threshold: float = 10.0,
                 radius: float = 1.5) -> Path:
    """Run Source Extractor on `image` and keep the detections within `radius` pixels of
    a true star: a FITS_LDAC catalogue PSFEx reads.

    Parameters
    ----------
    image : path-like
        The exposure (ADU); its header GAIN is passed on.
    star_x, star_y : array_like
        0-based pixel positions of the true stars in this exposure.
    folder : path-like
        Working directory (created); the catalogue is ``<image stem>.cat`` there.
    vignet : int
        Side of the stamps stored for PSFEx, native pixels (odd).
    threshold : float
        Detection threshold, in units of the background rms.
    radius : float
        Matching radius, pixels.

    Returns
    -------
    pathlib.Path
        The catalogue of matched stars.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = Path(image).stem
    gain = float(fits.getheader(image).get("GAIN", 0.0))
    params = folder / "sex.param"
    params.write_text("\n".join(p.format(n=vignet) for p in _SEX_PARAMETERS) + "\n")
    raw = folder / f"{name}.all.cat"
    (folder / "sex.cfg").write_text(
        f"CATALOG_TYPE FITS_LDAC\nPARAMETERS_NAME {params.name}\n"
        f"DETECT_THRESH {threshold}\nANALYSIS_THRESH {threshold}\nDETECT_MINAREA 5\n"
        "FILTER N\nPHOT_APERTURES 12\nSATUR_LEVEL 1e12\nPIXEL_SCALE 0\nBACK_SIZE 128\n"
        f"GAIN {gain}\nCHECKIMAGE_TYPE NONE\nVERBOSE_TYPE QUIET\nCLEAN N\n")
    _run(["source-extractor", str(Path(image).resolve()), "-c", "sex.cfg", "-CATALOG_NAME",
          raw.name], folder)
    x = np.asarray(star_x, dtype=np.float64) + 1.0  # Source Extractor's 1-based pixels
    y = np.asarray(star_y, dtype=np.float64) + 1.0
    output = folder / f"{name}.cat"
    with fits.open(raw) as hdus:
        objects = hdus[2].data
        distance = np.hypot(objects["X_IMAGE"][:, None] - x[None, :],
                            objects["Y_IMAGE"][:, None] - y[None, :])
        keep = (distance.min(axis=1) < radius) if len(x) else np.zeros(len(objects), bool)
        hdus[2].data = objects[keep]
        hdus.writeto(output, overwrite=True)
    return output


def fit_psfex(catalogue: FilePath, folder: FilePath, degree: int = 2, size: int = 31,
              sampling: float = 1.0) -> Path:
    """Fit a PSFEx model to the stars of a :func:`detect_stars` catalogue.

    Parameters
    ----------
    catalogue : path-like
    folder : path-like
    degree : int
        Degree of the polynomial of (X_IMAGE, Y_IMAGE) the basis coefficients follow.
    size : int
        PSF side in model pixels (odd, at most the catalogue's vignet).
    sampling : float
        PSF_SAMPLING: native pixels per model pixel.

    Returns
    -------
    pathlib.Path
        The ``.psf`` file.
    """
    folder = Path(folder)
    (folder / "psfex.cfg").write_text(
        f"BASIS_TYPE PIXEL_AUTO\nPSF_SIZE {size},{size}\nPSFVAR_KEYS X_IMAGE,Y_IMAGE\n"
        f"PSFVAR_DEGREES {degree}\nPSF_SAMPLING {sampling}\nSAMPLE_AUTOSELECT N\n"
        "SAMPLE_MINSN 20\nSAMPLE_FLAGMASK 0x00fe\nCHECKPLOT_TYPE NONE\nCHECKIMAGE_TYPE NONE\n"
        "WRITE_XML N\nVERBOSE_TYPE QUIET\n")
    catalogue = Path(catalogue).resolve()
    _run(["psfex", str(catalogue), "-c", "psfex.cfg", "-PSF_DIR", str(folder.resolve())],
         folder)
    path = folder / (catalogue.stem + ".psf")
    if not path.is_file():
        raise RuntimeError(f"psfex wrote no {path.name}")
    return path


def fit_piff(image: FilePath, star_x: npt.ArrayLike, star_y: npt.ArrayLike, folder: FilePath,
             pixel_scale: float, order: int = 2, stamp_size: int = 21,
             model_scale: float = 0.5, model_size: int = 25) -> Path:
    """Fit a PIFF pixel-grid model, its pixels a polynomial of the position, to the stars.

    Parameters
    ----------
    image : path-like
        The exposure (ADU, header BIAS and SKY subtracted by PIFF's sky estimate).
    star_x, star_y : array_like
        0-based positions of the stars (e.g. the matched detections).
    folder : path-like
    pixel_scale : float
        Native pixel scale, arcsec.
    order : int
        Polynomial order of the interpolation across the field.
    stamp_size : int
        Side of the star stamps, native pixels.
    model_scale : float
        Model pixel, in native pixels (0.5: sampled twice as finely as the data, which
        the sub-pixel phases of many stars constrain).
    model_size : int
        Model side, model pixels.

    Returns
    -------
    pathlib.Path
        The PIFF file.
    """
    try:
        import piff  # type: ignore[import-untyped]
    except ImportError:
        raise InvalidArgumentError("fit_piff needs the optional package 'piff'") from None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = Path(image).stem
    stars = folder / f"{name}.piff_stars.fits"
    Table({"x": np.asarray(star_x, dtype=np.float64) + 1.0,
           "y": np.asarray(star_y, dtype=np.float64) + 1.0}).write(stars, overwrite=True)
    header = fits.getheader(image)
    output = folder / f"{name}.piff"
    config: dict[str, Any] = {
        "input": {"image_file_name": str(image), "cat_file_name": str(stars), "x_col": "x",
                  "y_col": "y", "stamp_size": stamp_size, "gain": float(header.get("GAIN", 1.0)),
                  "sky": float(header.get("BIAS", 0.0)) + float(header.get("SKY", 0.0))},
        "psf": {"type": "Simple",
                "model": {"type": "PixelGrid", "scale": model_scale * pixel_scale,
                          "size": model_size},
                "interp": {"type": "BasisPolynomial", "order": order}},
        "output": {"file_name": str(output)}, "verbose": 0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        piff.piffify(config)
    return output


def _effective(psf: Any, x: float, y: float) -> FloatArray:
    """The model's oversampled image at (x, y) convolved with the native pixel when its
    images exclude it (``pixel_response`` True): the effective PSF, sampled finely."""
    image: FloatArray = np.asarray(psf.at(x, y), dtype=np.float64)
    if getattr(psf, "pixel_response", True):
        k = int(psf.oversampling)
        kernel = np.ones(k) / k
        # The native pixel is k model pixels wide; k odd keeps the image centred.
        image = np.apply_along_axis(np.convolve, 0, image, kernel, mode="same")
        image = np.apply_along_axis(np.convolve, 1, image, kernel, mode="same")
    return image


#: Gaussian weight (native pixels) of the native-pixel moments: wider than these PSFs, so
#: that the moments converge on images a pixel or two across (adaptive ones collapse there).
NATIVE_WEIGHT_SIGMA = 1.5


def _weighted_moments(image: FloatArray, sigma: float) -> FloatArray:
    """(ε1, ε2, det(Q)^(1/4)) of `image` with a round Gaussian weight of `sigma` pixels
    centred on the image's own weighted centroid."""
    ny, nx = image.shape
    y, x = np.mgrid[0:ny, 0:nx].astype(np.float64)
    cx, cy = (nx - 1) / 2.0, (ny - 1) / 2.0
    for _ in range(20):
        w = image * np.exp(-0.5 * ((x - cx) ** 2 + (y - cy) ** 2) / sigma ** 2)
        cx, cy = (w * x).sum() / w.sum(), (w * y).sum() / w.sum()
    dx, dy = x - cx, y - cy
    w = image * np.exp(-0.5 * (dx * dx + dy * dy) / sigma ** 2)
    s = w.sum()
    q11, q22, q12 = (w * dx * dx).sum() / s, (w * dy * dy).sum() / s, (w * dx * dy).sum() / s
    det = q11 * q22 - q12 * q12
    denominator = q11 + q22 + 2.0 * np.sqrt(det)
    return np.array([(q11 - q22) / denominator, 2.0 * q12 / denominator, det ** 0.25])


def _native_moments(effective: FloatArray, k: int) -> FloatArray:
    """Moments (ε1, ε2, size) of the native-pixel images of a point source, one per
    sub-pixel phase (the k x k ways of sampling every k-th fine pixel), averaged."""
    out = [_weighted_moments(effective[py::k, px::k], NATIVE_WEIGHT_SIGMA)
           for py in range(k) for px in range(k)]
    result: FloatArray = np.mean(np.array(out), axis=0)
    return result


def psf_residuals(model: Any, truth: Any, x: npt.ArrayLike, y: npt.ArrayLike,
                  native: bool = False) -> Tuple[FloatArray, FloatArray, FloatArray]:
    """Model minus truth at positions (x, y): (Δe1, Δe2, Δsize/size).

    Both are PSF models (``.at(x, y)``, ``.oversampling``, ``.pixel_response``) of the same
    odd oversampling; each is compared as the effective PSF (convolved with the native
    pixel when its images exclude it), with the adaptive moments of
    :func:`~lensmc.pipeline.psf_models.psf_moments` (size: det(Q)^(1/4)).

    Parameters
    ----------
    model, truth : PSF models
    x, y : array_like
        0-based pixel positions.
    native : bool
        False: adaptive moments of the finely sampled effective PSFs. True: moments of
        what a measurement sees, a point source's native-pixel image (weighted by a round
        Gaussian of :data:`NATIVE_WEIGHT_SIGMA` pixels), averaged over the k x k sub-pixel
        phases (k the oversampling). For an undersampled PSF the two differ: a
        model fitted to native-pixel star images is constrained at native sampling, and
        its fine structure between the pixels (which the fine comparison weighs) is not.

    Raises
    ------
    InvalidArgumentError
        When the oversamplings differ or are even.
    """
    from ..pipeline.psf_models import psf_moments

    if model.oversampling != truth.oversampling or model.oversampling % 2 == 0:
        raise InvalidArgumentError("model: the same odd oversampling as the truth is needed")
    k = int(model.oversampling)
    out = []
    for a, b in zip(np.atleast_1d(x), np.atleast_1d(y)):
        if native:
            m = _native_moments(_effective(model, a, b), k)
            t = _native_moments(_effective(truth, a, b), k)
        else:
            m = np.array(psf_moments(_effective(model, a, b), k))
            t = np.array(psf_moments(_effective(truth, a, b), k))
        out.append((m[0] - t[0], m[1] - t[1], m[2] / t[2] - 1.0))
    residuals = np.array(out).reshape(-1, 3)
    return residuals[:, 0], residuals[:, 1], residuals[:, 2]
