"""Helpers shared by the simulator tests: a small patch's settings and its exposures in
electrons.

Small patches throughout (a few objects, one or two exposures), so that the tests run in
seconds; the ``small_run`` fixture built from them is in ``conftest.py``.
"""

import numpy as np
from astropy.io import fits

from lensmc.simulation import SimulationConfig


def small_config(**layout):
    """A grid patch of 6 galaxies and 2 stars, 2 dithered exposures, 4 clones."""
    config = SimulationConfig()
    config.layout.n_galaxies = 6
    config.layout.n_stars = 2
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    for key, value in layout.items():
        setattr(config.layout, key, value)
    return config


def background_subtracted_electrons(path):
    """An exposure in e- above bias and sky, as downstream code computes it from the keys."""
    with fits.open(path) as hdul:
        header = hdul[0].header
        adu = hdul[0].data.astype(np.float64)
    return (adu - header["BIAS"] - header["SKY"]) * header["GAIN"], header
