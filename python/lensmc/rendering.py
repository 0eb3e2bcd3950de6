"""Galaxy templates, PSF convolution and rendering of bulge+disc stamps.

The three objects mirror the C++ classes: a :class:`TemplateBank` (radial Fourier templates,
built once and shared), a :class:`PSFConvolver` (one PSF on the Fourier grid of one stamp
size) and a :class:`GalaxyRenderer` (bank + convolver + the exposure's local Jacobian).

The bank's default model is the paper's (exponential disc cut at 4.5 r_e, n = 1 bulge with
r_h = 0.15 r_e cut at 4.5 r_h), which the simulator draws too. ``TemplateBank.preset(
"long_disc")`` (``lensmc measure --model-preset long_disc``) cuts the disc at 8 r_e: it
ranks first in the model-bias grid on galaxies the model does not describe
(benchmarks/README.md, "Template defaults from model bias") but moves m by +3.7e-3 on
galaxies truncated as the paper's model.

Examples
--------
>>> import numpy as np, lensmc
>>> bank = lensmc.TemplateBank()
>>> y, x = np.mgrid[-31:32, -31:32]
>>> psf = np.exp(-0.5 * (x**2 + y**2) / 2.0**2)          # odd-sized, centred, oversampled x3
>>> conv = lensmc.PSFConvolver(psf / psf.sum(), stamp_size=32)
>>> renderer = lensmc.GalaxyRenderer(bank, conv, jacobian=[[0.1, 0], [0, 0.1]])
>>> disc, bulge = renderer.render(e1=0.2, e2=-0.1, re=0.3)
>>> round(float(disc.sum()), 6)
1.0
"""

import warnings
from typing import Literal, Optional, Tuple

import numpy as np
import numpy.typing as npt

from . import _core
from ._arrays import FloatArray, as_image, as_jacobian, to_array
from ._scalars import as_integer, as_real
from .errors import InvalidArgumentError, PSFNormalisationWarning

__all__ = ["MODEL_PRESETS", "TemplateBank", "PSFConvolver", "GalaxyRenderer"]

#: Relative deviation of a PSF image's sum from 1 above which a warning is issued.
PSF_SUM_TOLERANCE = 1e-3

#: A profile component of the bank.
Component = Literal["disc", "bulge"]


#: Names of the template models :meth:`TemplateBank.preset` knows: ``"default"`` (the
#: defaults, chosen by measured model bias: benchmarks/README.md, "Template defaults from
#: model bias") and ``"paper"`` (the paper's model, DESIGN.md section 2).
MODEL_PRESETS = ("default", "paper", "long_disc")
#: The disc cut of the "long_disc" preset, in scale lengths.
LONG_DISC_TRUNCATION = 8.0


class TemplateBank:
    """Radial Fourier templates of the truncated, unit-flux disc and bulge profiles.

    Parameters
    ----------
    disc_truncation : float, optional
        Disc cut-off radius in disc scale lengths (the paper's r_max / r_e).
    bulge_sersic_index : float, optional
        Bulge Sérsic index n_b.
    bulge_size_ratio : float, optional
        Bulge half-light radius over disc scale length, r_h / r_e.
    bulge_truncation : float, optional
        Bulge cut-off radius in bulge half-light radii.
    kappa_max, kappa_step : float, optional
        Extent and spacing of the tables in the dimensionless wavenumber k r_e.

    Notes
    -----
    Every argument left out (or None) takes the engine's default (``lensmc.ProfileConfig``);
    :meth:`preset` builds the named models, e.g. ``TemplateBank.preset("paper")``.
    Built once (0.1-1 s); immutable and safe to share between threads.
    """

    def __init__(self, disc_truncation: Optional[float] = None,
                 bulge_sersic_index: Optional[float] = None,
                 bulge_size_ratio: Optional[float] = None,
                 bulge_truncation: Optional[float] = None,
                 kappa_max: Optional[float] = None, kappa_step: Optional[float] = None) -> None:
        self._core = _core.TemplateBank(_profile_config(
            _core.ProfileConfig(), disc_truncation=disc_truncation,
            bulge_sersic_index=bulge_sersic_index, bulge_size_ratio=bulge_size_ratio,
            bulge_truncation=bulge_truncation, kappa_max=kappa_max, kappa_step=kappa_step))

    @classmethod
    def preset(cls, name: str, **overrides: float) -> "TemplateBank":
        """The bank of a named model (:data:`MODEL_PRESETS`), with optional overrides.

        Parameters
        ----------
        name : {"default", "paper", "long_disc"}
            ``"default"``: the defaults; ``"paper"``: the paper's model (disc cut at
            4.5 r_e, n_b = 1 bulge with r_h = 0.15 r_e cut at 4.5 r_h), today the same as
            the defaults; ``"long_disc"``: the paper's model with the disc cut at 8 r_e,
            which ranks first in the model-bias grid (less bias on untruncated discs and
            small galaxies, +3.7e-3 on galaxies truncated as the paper's).
        **overrides : float
            Constructor arguments that replace the preset's values.

        Raises
        ------
        InvalidArgumentError
            If `name` is not a preset, or an override is not a constructor argument.
        """
        if name not in MODEL_PRESETS:
            raise InvalidArgumentError(f"name: expected one of {', '.join(MODEL_PRESETS)}, "
                                       f"got {name!r}")
        unknown = sorted(set(overrides) - set(_PROFILE_FIELDS))
        if unknown:
            raise InvalidArgumentError(f"{unknown[0]}: not a template bank setting")
        base = _core.ProfileConfig() if name == "default" else _core.ProfileConfig.paper()
        values = {field: getattr(base, field) for field in _PROFILE_FIELDS}
        if name == "long_disc":
            values["disc_truncation"] = LONG_DISC_TRUNCATION
        values.update(overrides)
        return cls(**values)

    @property
    def config(self) -> _core.ProfileConfig:
        """The profile configuration (a read-only copy)."""
        return self._core.config

    def value(self, component: Component, kappa: npt.ArrayLike) -> FloatArray:
        """Interpolated template T(kappa) of ``"disc"`` or ``"bulge"`` at kappa = k r_e."""
        values = np.asarray(kappa, dtype=np.float64)
        return self._core.value(component, np.ascontiguousarray(values))

    def exact(self, component: Component, kappa: float) -> float:
        """The template computed directly by quadrature at one kappa (slow; for checks)."""
        return self._core.exact(component, float(kappa))

    def truncated_flux_fraction(self, component: Component) -> float:
        """Fraction of the untruncated profile's flux inside the truncation radius."""
        return self._core.truncated_flux_fraction(component)


#: The settings of a template bank (the constructor's arguments, ProfileConfig's fields).
_PROFILE_FIELDS = ("disc_truncation", "bulge_sersic_index", "bulge_size_ratio",
                   "bulge_truncation", "kappa_max", "kappa_step")


def _profile_config(config: "_core.ProfileConfig",
                    **values: Optional[float]) -> "_core.ProfileConfig":
    """`config` with the given fields replaced (None keeps a field's value)."""
    for name, value in values.items():
        if value is not None:
            setattr(config, name, as_real(value, name))
    return config


class PSFConvolver:
    """A PSF on the Fourier grid of one stamp size, with the pixel response.

    Parameters
    ----------
    psf : array_like, shape (ny, nx)
        PSF image oversampled by `oversampling`, without the pixel response. Odd sizes are
        centred on their central pixel; even sizes need `centre`.
    stamp_size : int
        Side N of the square native-pixel stamps this convolver renders.
    oversampling : int
        Integer oversampling factor of the PSF image and of the model grid.
    centre : (float, float), optional
        PSF centre (x, y) in the image's 0-based pixel coordinates. Required for even sizes:
        ``(n/2, n/2)`` for the N/2 convention, ``((n-1)/2, (n-1)/2)`` for the geometric one.
    bulge_psf : array_like, optional
        A separate PSF image for the bulge (same conventions); `bulge_centre` as `centre`.
    pixel_response : bool
        Convolve with the exact native-pixel top-hat (default True).
    support_threshold : float
        Skip model frequencies where the modulus of the PSF's Fourier transform times the
        pixel response is at most this.
    max_centroid_offset : float
        Largest allowed distance (native pixels) between the PSF centroid and `centre`.

    Warns
    -----
    PSFNormalisationWarning
        If the PSF does not sum to 1 within 1e-3; it is renormalised to 1.

    Raises
    ------
    InvalidArgumentError
        For non-finite pixels, a non-positive sum, an even size without `centre`, a centroid
        far from the centre, or bad settings; the message names the argument.
    """

    def __init__(self, psf: npt.ArrayLike, stamp_size: int, oversampling: int = 3,
                 centre: Optional[Tuple[float, float]] = None,
                 bulge_psf: Optional[npt.ArrayLike] = None,
                 bulge_centre: Optional[Tuple[float, float]] = None, pixel_response: bool = True,
                 support_threshold: float = 1e-6, max_centroid_offset: float = 0.5) -> None:
        # Bounds of a C int; the engine checks the usable ranges and names the argument.
        stamp_size = as_integer(stamp_size, "stamp_size", 1, 2**31 - 1)
        oversampling = as_integer(oversampling, "oversampling", 1, 2**31 - 1)
        if not (isinstance(pixel_response, (bool, np.bool_)) or pixel_response in (0, 1)):
            raise InvalidArgumentError(f"pixel_response: must be True or False, got "
                                       f"{pixel_response!r}")
        config = _core.ConvolverConfig()
        config.stamp_size = stamp_size
        config.oversampling = oversampling
        config.pixel_response = bool(pixel_response)
        config.support_threshold = as_real(support_threshold, "support_threshold")
        config.max_centroid_offset = as_real(max_centroid_offset, "max_centroid_offset")
        image = as_image(psf, "psf")
        bulge = None if bulge_psf is None else as_image(bulge_psf, "bulge_psf")
        self._core = _core.PSFConvolver(
            image, config, _centre(centre, "centre"), bulge, _centre(bulge_centre, "bulge_centre")
        )
        for component, name in ((0, "psf"), (1, "bulge_psf")):
            total = self._core.input_sum(component)
            if abs(total - 1.0) > PSF_SUM_TOLERANCE and (component == 0 or bulge is not None):
                warnings.warn(f"{name}: sums to {total:.6g}, not 1; renormalised to 1",
                              PSFNormalisationWarning, stacklevel=2)

    @property
    def stamp_size(self) -> int:
        """Side N of the native-pixel stamps."""
        return self._core.stamp_size

    @property
    def oversampling(self) -> int:
        """Integer oversampling of the model grid."""
        return self._core.oversampling

    @property
    def support_fraction(self) -> float:
        """Fraction of the model's Fourier grid inside the PSF support (what a render visits)."""
        return self._core.support_fraction


class GalaxyRenderer:
    """Renders PSF-convolved, unit-flux disc and bulge stamps for one exposure.

    Parameters
    ----------
    bank : TemplateBank
    convolver : PSFConvolver
    jacobian : array_like, shape (2, 2)
        Local WCS Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]] in arcsec per pixel, with x the
        column and y the row index, u towards decreasing RA and v towards increasing Dec.
    offset : (float, float)
        Astrometric correction (du, dv) in arcsec added to every galaxy's offset.
    """

    def __init__(self, bank: TemplateBank, convolver: PSFConvolver,
                 jacobian: npt.ArrayLike = ((0.1, 0.0), (0.0, 0.1)),
                 offset: npt.ArrayLike = (0.0, 0.0)) -> None:
        if not isinstance(bank, TemplateBank):
            raise InvalidArgumentError("bank: expected a lensmc.TemplateBank")
        if not isinstance(convolver, PSFConvolver):
            raise InvalidArgumentError("convolver: expected a lensmc.PSFConvolver")
        j = as_jacobian(jacobian)
        shift = to_array(offset, "offset", np.float64)
        if shift.shape != (2,) or not np.all(np.isfinite(shift)):
            raise InvalidArgumentError("offset: expected two finite numbers (du, dv) in arcsec")
        self._core = _core.GalaxyRenderer(
            bank._core, convolver._core, _core.Jacobian(j[0, 0], j[0, 1], j[1, 0], j[1, 1]),
            float(shift[0]), float(shift[1]),
        )

    @property
    def stamp_size(self) -> int:
        """Side N of the rendered stamps."""
        return self._core.stamp_size

    def render(self, e1: float = 0.0, e2: float = 0.0, re: float = 0.3, du: float = 0.0,
               dv: float = 0.0, components: Literal["both", "disc", "bulge"] = "both",
               ) -> Tuple[Optional[FloatArray], Optional[FloatArray]]:
        """Render the disc and/or bulge of a galaxy.

        Parameters
        ----------
        e1, e2 : float
            Ellipticity (a-b)/(a+b) e^{2i phi} on the tangent plane; |e| < 1.
        re : float
            Disc scale length (semi-major axis) in arcsec; the bulge's half-light radius is
            the bank's `bulge_size_ratio` times it.
        du, dv : float
            Offset from the stamp's nominal centre, pixel (N//2, N//2), in arcsec.
        components : {"both", "disc", "bulge"}

        Returns
        -------
        (disc, bulge) : tuple of numpy.ndarray or None
            (N, N) images of unit total flux, convolved with the PSF and the pixel response;
            None for a component not requested.
        """
        params = _core.GalaxyParams(float(e1), float(e2), float(re), float(du), float(dv))
        return self._core.render(params, components)


def _centre(value: Optional[npt.ArrayLike], name: str) -> Optional[Tuple[float, float]]:
    if value is None:
        return None
    centre = to_array(value, name, np.float64)
    if centre.shape != (2,) or not np.all(np.isfinite(centre)):
        raise InvalidArgumentError(f"{name}: expected two finite numbers (x, y) in pixels")
    return float(centre[0]), float(centre[1])
