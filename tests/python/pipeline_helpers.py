"""Helpers shared by the catalogue-pipeline tests: measurement settings, a small grid field's
simulation settings, hand-painted scenes, altered exposures and PSFs, table checks.

The fixtures built from them (``bank``, ``field``) are in ``conftest.py``.
"""

import numpy as np
from astropy.io import fits

from lensmc import MEASUREMENT_FLAGS, MeasureConfig
from lensmc.pipeline import PIPELINE_FLAGS, ExposureInput, PSFInput, measure_catalogue
from lensmc.simulation import InstrumentConfig, SimulationConfig
from lensmc.simulation import load_psf as simulation_psf
from lensmc.simulation.noise import bias_adu, expose
from lensmc.simulation.scene import LensMCStampRenderer, paint_exposure
from lensmc.simulation.wcs import exposure_wcs, local_jacobians


KEY_COLUMNS = ["G1", "G2", "E_VAR", "RE", "FLUX", "SNR", "SHEAR_WEIGHT"]
NO_DATA = MEASUREMENT_FLAGS["NO_DATA"]
OFF_IMAGE = PIPELINE_FLAGS["OFF_IMAGE"]
ERROR = PIPELINE_FLAGS["MEASUREMENT_ERROR"]


def fast():
    """MAP only: for tests of plumbing."""
    config = MeasureConfig()
    config.map_only = True
    return config


def short_chains(burn_in=200, samples=60):
    config = MeasureConfig()
    config.sampler.burn_in = burn_in
    config.sampler.samples = samples
    return config


def grid_config(galaxies=6, stars=1, exposures=2, exposure_time=565.0, magnitudes=(20.5, 22.5)):
    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = galaxies
    config.layout.n_stars = stars
    config.instrument.n_exposures = exposures
    config.instrument.exposure_time = exposure_time
    config.instrument.dither = "subpixel" if exposures > 1 else "none"
    config.shear.n_clones = 1
    config.population.galaxy_magnitudes = magnitudes
    return config


def measure(field, bank, catalogue=None, exposures=None, psfs=None, config=None,
            pipeline=None, **kwargs):
    """measure_catalogue on `field` (`config`: the MeasureConfig, `pipeline`: the
    PipelineConfig)."""
    _, default_exposures, default_psfs, default_catalogue = field
    return measure_catalogue(exposures or default_exposures, psfs or default_psfs,
                             default_catalogue if catalogue is None else catalogue,
                             measure_config=config or fast(), config=pipeline, bank=bank,
                             progress=False, **kwargs)


def tile_files(directory):
    """The tile files of a run directory, in tile order."""
    return sorted(directory.glob("tile-*.jsonl"))


def assert_no_unflagged_nan(table):
    clean = table[table["FIT_FLAGS"] == 0]
    for name in KEY_COLUMNS:
        assert np.all(np.isfinite(clean[name])), name


def assert_tables_identical(a, b):
    assert a.colnames == b.colnames
    for name in a.colnames:
        np.testing.assert_array_equal(np.asarray(a[name]), np.asarray(b[name]), err_msg=name)


def paint(objects, side, seed, psf_path, bank, instrument=None):
    """An ExposureInput of galaxies at pixel positions (pure discs), with Euclid-like noise.

    `objects`: dict of arrays x, y, mag, e1, e2, re. Returns (exposure, ra, dec).
    """
    inst = instrument or InstrumentConfig()
    psf = simulation_psf(psf_path, 3)
    wcs = exposure_wcs((side, side), inst.centre, inst.pixel_scale)
    x, y = np.asarray(objects["x"], float), np.asarray(objects["y"], float)
    electrons = 10 ** (-0.4 * (np.asarray(objects["mag"]) - inst.zero_point)) * inst.exposure_time
    image = paint_exposure((side, side), LensMCStampRenderer(bank, psf), x, y,
                           local_jacobians(wcs, x, y), np.full(len(x), 64), electrons,
                           np.asarray(objects["e1"]), np.asarray(objects["e2"]),
                           np.asarray(objects["re"]), np.zeros(len(x)))
    adu = expose(image, inst, np.random.default_rng(seed))
    ra, dec = wcs.wcs_pix2world(x, y, 0)
    exposure = ExposureInput(adu, wcs, zero_point=inst.zero_point, gain=inst.gain,
                             exposure_time=inst.exposure_time, bias=bias_adu(inst),
                             name=f"painted{seed}")
    return exposure, ra, dec


def with_image(exposure, image, **changes):
    values = dict(image=image, wcs=exposure.wcs, zero_point=exposure.zero_point,
                  gain=exposure.gain, exposure_time=exposure.exposure_time, bias=exposure.bias,
                  weight=exposure.weight, mask=exposure.mask, name=exposure.name)
    values.update(changes)
    return ExposureInput(**values)


def first_object_pixel(field, k=0):
    """(x, y) of object k in each exposure."""
    result, exposures, _, _ = field
    truth = result.truth
    return [tuple(float(v) for v in e.wcs.world_to_pixel_values(truth["RA"][k], truth["DEC"][k]))
            for e in exposures]


def psf_variant(psfs, image, **kwargs):
    return PSFInput(image=image, oversampling=psfs[0].oversampling, name="test.psf", **kwargs)


def sip_header():
    header = fits.Header()
    header.update({"CTYPE1": "RA---TAN-SIP", "CTYPE2": "DEC--TAN-SIP", "CRVAL1": 359.99,
                   "CRVAL2": -40.0, "CRPIX1": 120.0, "CRPIX2": 80.0, "CUNIT1": "deg",
                   "CUNIT2": "deg", "A_ORDER": 2, "B_ORDER": 2, "A_0_2": 2e-6, "A_1_1": -3e-6,
                   "A_2_0": 1e-6, "B_0_2": -1e-6, "B_1_1": 2e-6, "B_2_0": 4e-6})
    scale, angle, skew = 0.1 / 3600, np.radians(30.0), 0.02
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    cd = scale * rotation @ np.array([[-1.0, skew], [0.0, 1.0]])
    for i in range(2):
        for j in range(2):
            header[f"CD{i + 1}_{j + 1}"] = cd[i, j]
    return header
