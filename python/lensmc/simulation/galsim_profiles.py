"""Galaxies and stars drawn by GalSim: an independent renderer, e.g. for model-bias studies.

The profiles are the ones our renderer draws, built from GalSim's own Sérsic tables:

* disc ``Sersic(n=1, scale_radius=r_e, trunc=t_d r_e)``;
* bulge exp(-b (r/r_h)^{1/n_b}) with r_h = (r_h/r_e) r_e and the same approximate
  b = 2 n_b - 0.331 as the template bank (so not quite GalSim's exact half-light
  definition): ``Sersic(n=n_b, scale_radius=r_h / b^n_b, trunc=t_b r_h)``;
* both truncated and then normalised to unit flux (GalSim's default), mixed by B/T,
  given our ellipticity by ``shear(g1=e1, g2=e2).dilate(sqrt((1-|e|)/(1+|e|)))`` (semi-major
  axis kept), shifted by (du, dv);
* stars a ``DeltaFunction``;
* the PSF the same oversampled pixel-frame image, mapped to world coordinates with the
  local Jacobian divided by the oversampling, and drawn with the pixel response of the
  Jacobian's pixel (``method="auto"``).

GalSim is imported when this renderer is first built, so it stays an optional dependency.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

from .._arrays import FloatArray
from ..errors import InvalidArgumentError
from .config import GalaxyModelConfig
from .psf_models import PSFImage

__all__ = ["GalSimStampRenderer"]


class GalSimStampRenderer:
    """Unit-flux stamps drawn by GalSim, for one PSF (same interface as
    :class:`~.scene.LensMCStampRenderer`).

    Parameters
    ----------
    psf : PSFImage
    galaxy_model : GalaxyModelConfig
    bulge_sersic_b : float
        The bulge profile's b, from the template bank's configuration.

    Raises
    ------
    InvalidArgumentError
        If GalSim is not installed.
    """

    def __init__(self, psf: PSFImage, galaxy_model: GalaxyModelConfig,
                 bulge_sersic_b: float) -> None:
        try:
            import galsim
        except ImportError:
            raise InvalidArgumentError("galaxy_model.renderer: 'galsim' needs GalSim "
                                       "(pip install 'lensmc[galsim]')") from None
        self._galsim = galsim
        self._psf = psf
        self._model = galaxy_model
        self._b = bulge_sersic_b
        # Tighter than the defaults so that GalSim's approximations stay near 1e-4 of the
        # flux, well below the shape effects the simulations are for.
        self._gsparams = galsim.GSParams(folding_threshold=1e-3, maxk_threshold=1e-4)
        # The PSF image is band-limited; a wide Lanczos kernel interpolates it the way our
        # renderer's discrete Fourier transform does, up to ~1e-4 ripple.
        self._interpolant = galsim.Lanczos(11)

    def render(self, n: int, jacobian: FloatArray, e1: float, e2: float, re: float, du: float,
               dv: float, bulge_fraction: float, psf: Optional[FloatArray] = None,
               ) -> FloatArray:
        """An n x n unit-flux stamp centred on pixel (n//2, n//2) plus (du, dv) arcsec; with
        `psf` (the PSF image at the object, same oversampling), through that PSF."""
        galsim = self._galsim
        j = np.asarray(jacobian, dtype=np.float64)
        psf_profile = galsim.InterpolatedImage(
            galsim.Image(self._psf.image if psf is None else psf,
                         wcs=galsim.JacobianWCS(*(j / self._psf.oversampling).ravel())),
            x_interpolant=self._interpolant, gsparams=self._gsparams)
        profile = self._galaxy(e1, e2, re, bulge_fraction) if re > 0 else galsim.DeltaFunction()
        image = galsim.ImageD(n, n, wcs=galsim.JacobianWCS(*j.ravel()))
        galsim.Convolve(profile.shift(du, dv), psf_profile, gsparams=self._gsparams).drawImage(
            image=image, method="auto", center=galsim.PositionD(n // 2 + 1, n // 2 + 1))
        stamp: FloatArray = image.array
        return stamp

    def _galaxy(self, e1: float, e2: float, re: float, bulge_fraction: float) -> Any:
        galsim, model = self._galsim, self._model
        parts = []
        if bulge_fraction < 1.0:
            disc = galsim.Sersic(n=1, scale_radius=re, trunc=model.disc_truncation * re,
                                 gsparams=self._gsparams)
            parts.append(disc.withFlux(1.0 - bulge_fraction))
        if bulge_fraction > 0.0:
            rh = model.bulge_size_ratio * re
            bulge = galsim.Sersic(n=model.bulge_sersic_index,
                                  scale_radius=rh / self._b**model.bulge_sersic_index,
                                  trunc=model.bulge_truncation * rh, gsparams=self._gsparams)
            parts.append(bulge.withFlux(bulge_fraction))
        e = abs(complex(e1, e2))
        return galsim.Add(parts).shear(g1=e1, g2=e2).dilate(np.sqrt((1 - e) / (1 + e)))
