"""Settings of a simulation, with the paper's Euclid-VIS-like defaults (Sect. 3).

One :class:`SimulationConfig` holds everything a run needs apart from the output directory
and the seed; its parts group the settings by the module that uses them. Every part has a
``validate()`` that raises :class:`~lensmc.errors.InvalidArgumentError` naming the field at
fault, and the whole configuration converts to and from a plain dict (JSON) so that a run
can be repeated from the ``config.json`` it writes.
"""

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple

from ..constants import ARCSEC_PER_RADIAN, STAMP_SIZES
from ..errors import InvalidArgumentError

__all__ = [
    "InstrumentConfig",
    "PopulationConfig",
    "GalaxyModelConfig",
    "PSFConfig",
    "ShearConfig",
    "LayoutConfig",
    "SimulationConfig",
]

#: A stamp must span this many disc scale lengths (the template bank's requirement).
STAMP_SPAN_IN_RE = 18.0


def _require(condition: object, name: str, message: str) -> None:
    if not condition:
        raise InvalidArgumentError(f"{name}: {message}")


def _require_range(value: Sequence[float], name: str, low: Optional[float] = None,
                   high: Optional[float] = None) -> None:
    """Check an increasing (min, max) pair, optionally within [low, high]."""
    _require(len(value) == 2 and value[0] <= value[1], name, "expected (min, max) with min <= max")
    _require(low is None or value[0] >= low, name, f"minimum must be at least {low}")
    _require(high is None or value[1] <= high, name, f"maximum must be at most {high}")


@dataclass
class InstrumentConfig:
    """Detector, exposures and pointing.

    Attributes
    ----------
    pixel_scale : float
        Native pixel side, arcsec.
    zero_point : float
        AB magnitude of a source of 1 e-/s (MAGZP).
    exposure_time : float
        Exposure time tau, s.
    sky_rate, dark_rate : float
        Zodiacal background and dark current, e-/s/pixel.
    read_noise : float
        Gaussian read noise, e- rms.
    bias : float
        Bias level added before digitisation, e-.
    gain : float
        e-/ADU; images are written in integer ADU.
    n_exposures : int
        Exposures per patch and clone.
    dither : {"none", "subpixel"}
        "subpixel" shifts every exposure after the first by a uniform random offset in
        [0, 1) pixels along x and y, recorded in its WCS (CRPIX).
    centre : (float, float)
        (RA, Dec) in degrees of the TAN projection's reference point, the patch centre.
    """

    pixel_scale: float = 0.1
    zero_point: float = 25.719
    exposure_time: float = 565.0
    sky_rate: float = 0.225
    dark_rate: float = 0.001
    read_noise: float = 4.5
    bias: float = 2000.0
    gain: float = 3.1
    n_exposures: int = 4
    dither: str = "none"
    centre: Tuple[float, float] = (150.0, 2.0)

    def validate(self) -> None:
        for name in ("pixel_scale", "exposure_time", "gain"):
            _require(getattr(self, name) > 0, f"instrument.{name}", "must be positive")
        for name in ("sky_rate", "dark_rate", "read_noise", "bias"):
            _require(getattr(self, name) >= 0, f"instrument.{name}", "must be non-negative")
        _require(self.n_exposures >= 1, "instrument.n_exposures", "must be at least 1")
        _require(self.dither in ("none", "subpixel"), "instrument.dither",
                 "must be 'none' or 'subpixel'")
        _require(len(self.centre) == 2 and -90 < self.centre[1] < 90, "instrument.centre",
                 "expected (RA, Dec) in degrees with |Dec| < 90")


@dataclass
class PopulationConfig:
    """The parametric galaxy and star population (formulas in :mod:`.population`).

    Attributes
    ----------
    galaxy_magnitudes : (float, float)
        Range of galaxy magnitudes.
    galaxy_count_slope : float
        s in the galaxy counts dN/dm ∝ 10^{s m}.
    size_at_reference : float
        Median disc scale length r_e (arcsec) at `size_reference_magnitude`.
    size_reference_magnitude : float
    size_slope : float
        d log10(median r_e) / dm; negative: fainter galaxies are smaller.
    size_scatter : float
        Standard deviation of ln r_e about the median relation.
    size_range : (float, float)
        r_e is redrawn until it falls in this range, arcsec.
    bulge_fraction_beta : (float, float)
        Shape parameters (a, b) of the Beta distribution of the bulge-to-total flux ratio.
    ellipticity_sigma : float
        Standard deviation of each intrinsic ellipticity component.
    ellipticity_max : float
        Intrinsic ellipticities are redrawn until |ε| is below this.
    star_magnitudes : (float, float)
        Range of star magnitudes.
    star_count_slope : float
        s in the star counts dN/dm ∝ 10^{s m}.
    """

    galaxy_magnitudes: Tuple[float, float] = (20.0, 24.5)
    galaxy_count_slope: float = 0.3
    size_at_reference: float = 0.3
    size_reference_magnitude: float = 22.0
    size_slope: float = -0.12
    size_scatter: float = 0.4
    size_range: Tuple[float, float] = (0.05, 1.5)
    bulge_fraction_beta: Tuple[float, float] = (1.0, 3.0)
    ellipticity_sigma: float = 0.25
    ellipticity_max: float = 0.9
    star_magnitudes: Tuple[float, float] = (18.0, 26.0)
    star_count_slope: float = 0.1

    def validate(self) -> None:
        _require_range(self.galaxy_magnitudes, "population.galaxy_magnitudes")
        _require_range(self.star_magnitudes, "population.star_magnitudes")
        _require_range(self.size_range, "population.size_range", low=1e-3)
        _require(self.size_at_reference > 0, "population.size_at_reference", "must be positive")
        _require(self.size_scatter >= 0, "population.size_scatter", "must be non-negative")
        _require(len(self.bulge_fraction_beta) == 2 and min(self.bulge_fraction_beta) > 0,
                 "population.bulge_fraction_beta", "expected two positive numbers (a, b)")
        _require(self.ellipticity_sigma >= 0, "population.ellipticity_sigma",
                 "must be non-negative")
        _require(0 < self.ellipticity_max < 1, "population.ellipticity_max", "must be in (0, 1)")


@dataclass
class GalaxyModelConfig:
    """How galaxies are drawn.

    Attributes
    ----------
    renderer : {"lensmc", "galsim"}
        "lensmc" draws with our GalaxyRenderer; "galsim" draws the same profiles with GalSim, an
        independent renderer, e.g. for model-bias studies with a de Vaucouleurs bulge.
    bulge_sersic_index : float
        Bulge Sérsic index n_b (4 for de Vaucouleurs).
    bulge_size_ratio : float
        Bulge half-light radius over the disc scale length, r_h / r_e.
    disc_truncation, bulge_truncation : float
        Cut-off radii in units of r_e and r_h.

    The defaults are the paper's model (``lensmc.TemplateBank.preset("paper")``), as the
    paper's simulations and the measurement's default. A set matched to the "long_disc"
    preset needs ``disc_truncation=8.0``.
    """

    renderer: str = "lensmc"
    bulge_sersic_index: float = 1.0
    bulge_size_ratio: float = 0.15
    disc_truncation: float = 4.5
    bulge_truncation: float = 4.5

    def validate(self) -> None:
        _require(self.renderer in ("lensmc", "galsim"), "galaxy_model.renderer",
                 "must be 'lensmc' or 'galsim'")
        for name in ("bulge_sersic_index", "bulge_size_ratio", "disc_truncation",
                     "bulge_truncation"):
            _require(getattr(self, name) > 0, f"galaxy_model.{name}", "must be positive")
        # GalSim's Sersic profiles exist only for these indices.
        _require(self.renderer != "galsim" or 0.3 <= self.bulge_sersic_index <= 6.2,
                 "galaxy_model.bulge_sersic_index", "must be in [0.3, 6.2] for GalSim")


@dataclass
class PSFConfig:
    """The PSF: a user image or the built-in Euclid-like diffraction model.

    Attributes
    ----------
    file : str, optional
        FITS image of a PSF oversampled by `oversampling` (or by its OVERSAMP header key),
        odd-sized and centred on its central pixel, without the pixel response. If given,
        every patch uses it and the model settings below are ignored.
    oversampling : int
        Oversampling of the PSF image relative to the native pixels.
    size : int
        Side of the built-in model's image in oversampled pixels (odd).
    wavelengths : (float, float)
        Band of the built-in model, nm; monochromatic PSFs are averaged over it.
    n_wavelengths : int
        Number of wavelengths the band is sampled at.
    diameter : float
        Telescope aperture diameter, m.
    obscuration : float
        Central obscuration, as a fraction of the diameter.
    n_spiders : int
        Radial spider vanes (each gives a pair of diffraction spikes); 0 for none.
    spider_width : float
        Width of a vane, m.
    spider_angle : float
        Position angle of the first vane from the x axis, degrees.
    variation : {"constant", "random"}
        "constant": every patch uses (`e1`, `e2`); "random": each patch draws its PSF's
        ellipticity components uniformly from `e1_range` and `e2_range`.
    e1, e2 : float
        Ellipticity (a-b)/(a+b) of the model's isophotes, in the pixel frame.
    e1_range, e2_range : (float, float)
        Ranges of the random PSF ellipticity; the defaults are the paper's absolute ranges
        over the Euclid field of view.
    field_variation : {"none", "optical"}
        "none": one PSF image per patch, the same at every position. "optical": the PSF
        varies smoothly across each exposure's detector, the model above with a wavefront
        error whose defocus, astigmatism and coma are low-order polynomials of the field
        position (u, v), each in [-1, 1] from one edge of the detector to the other (see
        :mod:`lensmc.simulation.psf_field`). Every object, stars included, is drawn with
        the PSF at its own position in each exposure, and the truth PSF of each exposure
        is written as a FITS PSF grid.
    defocus : (float, float)
        (d0, d2): Z4 = d0 + d2 (u² + v²), waves rms at the band centre (field curvature).
    astigmatism : (float, float, float)
        (a6, a5, a2): Z6 = a6 + a2 (u² - v²), Z5 = a5 + 2 a2 u v (constant astigmatism and
        the Seidel term growing with the square of the field radius).
    coma : (float, float, float)
        (c8, c7, c1): Z8 = c8 + c1 u, Z7 = c7 + c1 v.
    exposure_jitter : float
        Standard deviation (waves rms) of a random offset, drawn per exposure, added to
        each of Z4..Z8: exposures of a patch then have different PSF fields (0: all
        exposures share one).
    field_nodes : int
        Nodes per axis of the field positions the optical model is computed at; the PSF in
        between is their tensor-product Lagrange interpolant, a smooth polynomial of (u, v)
        of degree field_nodes - 1 per axis.
    grid_spacing : int
        Largest node spacing, native pixels, of the truth PSF grid written for each
        exposure (the nodes span the detector evenly). The grid's linear interpolation
        differs from the field by up to ~2e-4 in ε at 32 pixels on a 400-pixel detector,
        and by (spacing / side)² less on larger ones.
    """

    file: Optional[str] = None
    oversampling: int = 3
    size: int = 95
    wavelengths: Tuple[float, float] = (650.0, 950.0)
    n_wavelengths: int = 13
    diameter: float = 1.2
    obscuration: float = 0.3
    n_spiders: int = 3
    spider_width: float = 0.02
    spider_angle: float = 90.0
    variation: str = "constant"
    e1: float = 0.03
    e2: float = 0.01
    e1_range: Tuple[float, float] = (-0.007, 0.055)
    e2_range: Tuple[float, float] = (-0.019, 0.043)
    field_variation: str = "none"
    defocus: Tuple[float, float] = (0.0, 0.035)
    astigmatism: Tuple[float, float, float] = (0.0, 0.0, 0.007)
    coma: Tuple[float, float, float] = (0.0, 0.0, 0.02)
    exposure_jitter: float = 0.0
    field_nodes: int = 5
    grid_spacing: int = 32

    def validate(self) -> None:
        _require(int(self.oversampling) == self.oversampling and self.oversampling >= 1,
                 "psf.oversampling", "must be a positive integer")
        _require(self.size >= 3 and self.size % 2 == 1, "psf.size", "must be odd and at least 3")
        _require(self.size <= STAMP_SIZES[-1] * self.oversampling, "psf.size",
                 f"must be at most {STAMP_SIZES[-1]} native pixels")
        _require_range(self.wavelengths, "psf.wavelengths", low=1e-3)
        _require(self.n_wavelengths >= 1, "psf.n_wavelengths", "must be at least 1")
        _require(self.diameter > 0, "psf.diameter", "must be positive")
        _require(0 <= self.obscuration < 1, "psf.obscuration", "must be in [0, 1)")
        _require(self.n_spiders >= 0, "psf.n_spiders", "must be non-negative")
        _require(self.spider_width >= 0, "psf.spider_width", "must be non-negative")
        _require(self.variation in ("constant", "random"), "psf.variation",
                 "must be 'constant' or 'random'")
        _require(self.file is None or self.variation == "constant", "psf.variation",
                 "a user PSF file cannot vary between patches")
        _require(abs(complex(self.e1, self.e2)) < 0.5, "psf.e1", "|(e1, e2)| must be below 0.5")
        _require_range(self.e1_range, "psf.e1_range", low=-0.3, high=0.3)
        _require_range(self.e2_range, "psf.e2_range", low=-0.3, high=0.3)
        _require(self.field_variation in ("none", "optical"), "psf.field_variation",
                 "must be 'none' or 'optical'")
        _require(self.file is None or self.field_variation == "none", "psf.field_variation",
                 "a user PSF file cannot vary across the field")
        for name, length in (("defocus", 2), ("astigmatism", 3), ("coma", 3)):
            values = getattr(self, name)
            _require(len(values) == length and all(abs(v) <= 1.0 for v in values),
                     f"psf.{name}", f"expected {length} coefficients of at most 1 wave")
        _require(0 <= self.exposure_jitter <= 0.2, "psf.exposure_jitter",
                 "must be in [0, 0.2] waves")
        _require(int(self.field_nodes) == self.field_nodes and 2 <= self.field_nodes <= 8,
                 "psf.field_nodes", "must be an integer in [2, 8]")
        _require(int(self.grid_spacing) == self.grid_spacing and self.grid_spacing >= 4,
                 "psf.grid_spacing", "must be an integer of at least 4 pixels")


@dataclass
class ShearConfig:
    """Shear and shape-noise cancellation.

    Attributes
    ----------
    magnitude : float
        |g| of the constant shear of a patch; its angle is random, uniform.
    n_clones : {1, 2, 4}
        Copies of each patch differing only in the galaxies' orientation: 4 rotate the
        intrinsic ellipticity phase by 0, 90, 180, 270 degrees (the galaxies by 0, 45, 90,
        135), 2 by 0 and 180 (ε and -ε); 1 makes no clones.
    """

    magnitude: float = 0.02
    n_clones: int = 4

    def validate(self) -> None:
        _require(0 <= self.magnitude < 1, "shear.magnitude", "must be in [0, 1)")
        _require(self.n_clones in (1, 2, 4), "shear.n_clones", "must be 1, 2 or 4")


@dataclass
class LayoutConfig:
    """Where objects go.

    Attributes
    ----------
    kind : {"grid", "random"}
        "grid": every object in its own cell of a square grid, cells wide enough that no
        two objects' light overlaps, with a random sub-pixel position; "random": uniform
        positions at `galaxy_density`, with realistic close neighbours.
    n_galaxies : int
        Galaxies per patch.
    n_stars : int, optional
        Stars per patch; default n_galaxies x star_density / galaxy_density.
    galaxy_density, star_density : float
        Number densities, arcmin^-2; the random field's area is n_galaxies / galaxy_density.
    grid_spacing : int, optional
        Grid cell side in pixels; default: the widest object's extent (truncation radius
        plus PSF half-size, on both sides) plus 2 pixels.
    image_size : int, optional
        Side of the (square) images in pixels, overriding the size derived from the layout.
    border : float
        Random positions keep this far from the image edges, arcsec.
    pair_fraction : float
        Random layout only: this fraction of the galaxies is moved next to a partner, another
        galaxy (each partner taken once, so at most half of them), at a distance drawn
        uniformly in `pair_separation` and a uniform random angle; 0 (the default) leaves
        every position uniform. With 0.25, half of the galaxies are in such pairs.
    pair_separation : (float, float)
        Range of the partners' distance, arcsec.
    """

    kind: str = "grid"
    n_galaxies: int = 100
    n_stars: Optional[int] = None
    galaxy_density: float = 30.0
    star_density: float = 6.0
    grid_spacing: Optional[int] = None
    image_size: Optional[int] = None
    border: float = 2.0
    pair_fraction: float = 0.0
    pair_separation: Tuple[float, float] = (0.5, 2.5)

    def validate(self) -> None:
        _require(self.kind in ("grid", "random"), "layout.kind", "must be 'grid' or 'random'")
        _require(self.n_galaxies >= 0, "layout.n_galaxies", "must be non-negative")
        _require(self.n_stars is None or self.n_stars >= 0, "layout.n_stars",
                 "must be non-negative")
        _require(self.galaxy_density > 0, "layout.galaxy_density", "must be positive")
        _require(self.star_density >= 0, "layout.star_density", "must be non-negative")
        _require(self.grid_spacing is None or self.grid_spacing >= 4, "layout.grid_spacing",
                 "must be at least 4 pixels")
        _require(self.image_size is None or self.image_size >= 8, "layout.image_size",
                 "must be at least 8 pixels")
        _require(self.border >= 0, "layout.border", "must be non-negative")
        _require(0 <= self.pair_fraction <= 0.5, "layout.pair_fraction", "must be in [0, 0.5]")
        _require(self.pair_fraction == 0 or self.kind == "random", "layout.pair_fraction",
                 "partners are placed only in the random layout")
        _require_range(self.pair_separation, "layout.pair_separation", low=0.0)


@dataclass
class SimulationConfig:
    """Everything a simulation needs apart from the output directory and the seed.

    Attributes
    ----------
    instrument, population, galaxy_model, psf, shear, layout
        The parts, see their classes.
    n_patches : int
        Independent patches, each with its own shear, population and (if the PSF varies)
        PSF.

    Examples
    --------
    >>> config = SimulationConfig()
    >>> config.layout.kind = "random"
    >>> config.shear.n_clones = 2
    >>> config.validate()
    """

    instrument: InstrumentConfig = field(default_factory=InstrumentConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    galaxy_model: GalaxyModelConfig = field(default_factory=GalaxyModelConfig)
    psf: PSFConfig = field(default_factory=PSFConfig)
    shear: ShearConfig = field(default_factory=ShearConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    n_patches: int = 1

    def validate(self) -> None:
        """Raise InvalidArgumentError naming the first invalid field."""
        for part in (self.instrument, self.population, self.galaxy_model, self.psf,
                     self.shear, self.layout):
            part.validate()
        _require(self.n_patches >= 1, "n_patches", "must be at least 1")
        scale = self.instrument.pixel_scale
        _require(self.population.size_range[1] * STAMP_SPAN_IN_RE <= STAMP_SIZES[-1] * scale,
                 "population.size_range",
                 f"galaxies above {STAMP_SIZES[-1] * scale / STAMP_SPAN_IN_RE:.3g}\" do not fit "
                 f"the largest stamp ({STAMP_SIZES[-1]} pixels)")
        if self.psf.file is None:
            # The model is sampled, not integrated, on the oversampled grid: that grid must
            # Nyquist-sample the diffraction pattern at the bluest wavelength.
            sampling = scale / self.psf.oversampling / ARCSEC_PER_RADIAN
            _require(sampling < self.psf.wavelengths[0] * 1e-9 / (2 * self.psf.diameter),
                     "psf.oversampling", "too small to Nyquist-sample the diffraction PSF")

    def to_dict(self) -> Dict[str, Any]:
        """The configuration as nested dicts of plain values (JSON-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "SimulationConfig":
        """Build from nested dicts as written by :meth:`to_dict`; missing fields keep their
        defaults, unknown ones raise InvalidArgumentError."""
        remaining = dict(values)
        parts: Dict[str, Any] = {}
        for item in dataclasses.fields(cls):
            if item.name not in remaining:
                continue
            value = remaining.pop(item.name)
            parts[item.name] = (_part_from_dict(item.default_factory, item.name, value)
                                if item.default_factory is not dataclasses.MISSING else value)
        _require(not remaining, "config", f"unknown fields {sorted(remaining)}")
        return cls(**parts)


def _part_from_dict(part_class: Any, name: str, values: Mapping[str, Any]) -> Any:
    known = {item.name: item for item in dataclasses.fields(part_class)}
    unknown = set(values) - set(known)
    _require(not unknown, name, f"unknown fields {sorted(unknown)}")
    # JSON turns tuples into lists; the dataclasses document tuples.
    return part_class(**{key: tuple(value) if isinstance(value, list) else value
                         for key, value in values.items()})
