"""The noise model (:mod:`lensmc.simulation.noise`): an empty field's pixel statistics."""

import math

import numpy as np
import pytest
from astropy.io import fits

from lensmc.simulation import SimulationConfig, background_variance_adu, simulate_field


def test_empty_field_noise_matches_model(tmp_path):
    """Mean and variance of empty exposures (ADU) are the noise model's: bias + (sky + dark)
    tau over G, and ((sky + dark) tau + read noise^2) / G^2 + 1/12 for the rounding."""
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = 0
    config.layout.n_stars = 0
    config.layout.image_size = 1024
    config.shear.n_clones = 1
    result = simulate_field(config, tmp_path, seed=3)
    inst = config.instrument
    pixels = np.concatenate([fits.getdata(f.image).ravel() for f in result.exposures])
    assert fits.getdata(result.exposures[0].image).dtype.kind == "i"
    expected_mean = (inst.bias + (inst.sky_rate + inst.dark_rate) * inst.exposure_time) / inst.gain
    expected_variance = (((inst.sky_rate + inst.dark_rate) * inst.exposure_time
                          + inst.read_noise**2) / inst.gain**2 + 1.0 / 12.0)
    assert background_variance_adu(inst) == pytest.approx(expected_variance, rel=1e-14)
    n = pixels.size
    assert pixels.mean() == pytest.approx(expected_mean, abs=5 * math.sqrt(expected_variance / n))
    # 5 sigma of the sample variance is 0.05 ADU^2: the 1/12 of digitisation is resolved.
    assert pixels.var() == pytest.approx(expected_variance,
                                         abs=5 * expected_variance * math.sqrt(2.0 / n))
    header = fits.getheader(result.exposures[0].image)
    assert header["BIAS"] == pytest.approx(inst.bias / inst.gain)
    assert header["SKY"] == pytest.approx((inst.sky_rate + inst.dark_rate) * inst.exposure_time
                                          / inst.gain)
    weight = fits.getdata(result.exposures[0].weight)
    assert weight.shape == (1024, 1024)
    assert np.allclose(weight, 1.0 / expected_variance, rtol=1e-6)
