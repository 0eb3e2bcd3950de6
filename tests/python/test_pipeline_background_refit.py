"""The objects' own light on the background pixels (:mod:`lensmc.pipeline.background_refit`).

A bright galaxy whose detection segment is its 1.5 sigma isophote leaves light on the
pixels the local background is estimated from, so the median subtracts too much (the
cause of a noise-dependent m of +1.5e-3, benchmarks/noise_bias.py). The fitted model's mean
over those pixels must account for it. Two stamps with opposite noise fields (+z, -z)
cancel the noise of the median to first order, so a small tolerance is meaningful.
"""

import numpy as np
import pytest
from astropy.table import Table
from astropy.wcs import WCS

import lensmc
from lensmc.measure import Exposure, measure_group, model_images
from lensmc.pipeline import PipelineConfig, measure_catalogue
from lensmc.pipeline.background_refit import median_shift, model_background, restore_background
from lensmc.pipeline.inputs import ExposureInput, PSFInput
from lensmc.pipeline.stamps import cut_stamp

N = 64
C = N // 2
SKY = 50.0
JACOBIAN = np.diag([0.1, 0.1])
GALAXY = (0.3, 0.1, 0.5, 0.0, 0.0)  # e1, e2, re (arcsec), du, dv
FLUX = 4000.0  # SNR ~ 400 at unit noise


@pytest.fixture(scope="module")
def setup(bank):
    y, x = np.indices((45, 45)) - 22
    psf = np.exp(-0.5 * (x**2 + y**2) / 5.0)
    psf /= psf.sum()
    convolver = lensmc.PSFConvolver(psf, stamp_size=N)
    probe = Exposure(np.zeros((N, N)), np.ones((N, N)), convolver, JACOBIAN, [(C, C)])
    (model,) = model_images([probe], [GALAXY], [(FLUX, 0.0)], bank)
    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval = [150.0, 2.0]
    wcs.wcs.crpix = [C + 1, C + 1]
    wcs.wcs.cd = np.diag([-0.1, 0.1]) / 3600.0
    z = np.random.default_rng(5).standard_normal((N, N))
    # The segment a 1.5 sigma detection would give; the light outside it is ~0.05 sigma.
    segment = (model > 1.5).astype(np.int64)
    exposures = [ExposureInput(image=SKY + model + sign * z, wcs=wcs, zero_point=25.0,
                               segmentation=segment) for sign in (1.0, -1.0)]
    return convolver, psf, exposures


def fast_map():
    config = lensmc.MeasureConfig()
    config.map_only = True
    return config


def test_model_light_on_the_background_pixels_is_what_the_median_took(setup, bank):
    convolver, _, exposures = setup
    raw, corrected = [], []
    for exposure in exposures:
        stamp = cut_stamp(exposure, C, C, N, {1}, 1.0)
        stamped = Exposure(stamp.data, stamp.weight, convolver, JACOBIAN, [(C, C)])
        results = measure_group([stamped], [1], bank, fast_map())
        (offset,) = model_background([stamped], [stamp.background_pixels], [stamp.noise],
                                     results, bank)
        raw.append(stamp.background - SKY)
        corrected.append(stamp.background - offset - SKY)
    # Without the correction the level is too high by several hundredths of sigma ...
    assert np.mean(raw) > 0.03
    # ... with it, by a fraction of that (two draws leave second-order noise of ~0.005;
    # the formula itself is checked against many draws below).
    assert abs(np.mean(corrected)) < 0.25 * np.mean(raw)


def test_median_shift_is_that_of_the_clipped_median_of_noisy_pixels():
    """Against astropy's sigma-clipped median of many noise draws: a faint wing (the mean
    of the signal) and a few bright pixels (one rank each, not their value)."""
    from astropy.stats import sigma_clip

    rng = np.random.default_rng(3)
    r = np.hypot(*np.indices((60, 60)) - 30.0)
    signal = 0.4 * np.exp(-r / 6.0)
    signal[:3, :3] = 50.0  # 9 bright pixels
    draws = [np.median(sigma_clip(signal.ravel() + rng.standard_normal(signal.size),
                                  sigma=3.0, maxiters=5, masked=False))
             for _ in range(300)]
    expected = np.mean(draws)
    assert median_shift(signal, 1.0) == pytest.approx(expected, abs=0.003)
    assert median_shift(signal, 1.0) < 0.5 * np.mean(signal)
    faint = 0.01 * signal[signal < 1]
    assert median_shift(faint, 1.0) == pytest.approx(np.mean(faint), rel=1e-3)


def test_restore_background_keeps_masked_pixels():
    data = np.array([[1.0, np.nan], [2.0, 3.0]])
    weight = np.array([[1.0, 0.0], [0.0, 2.0]])
    out = restore_background(data, weight, 0.5)
    assert out[0, 0] == 1.5 and np.isnan(out[0, 1]) and out[1, 0] == 2.0 and out[1, 1] == 3.5


def test_model_background_needs_finite_estimates(setup, bank):
    convolver, _, _ = setup
    stamped = Exposure(np.zeros((N, N)), np.ones((N, N)), convolver, JACOBIAN, [(C, C)])
    bad = {"map": [np.nan] * 7}
    assert model_background([stamped], [np.ones((N, N), bool)], [1.0], [bad], bank) is None


def test_pipeline_fits_again_with_the_model_light_added_back(setup, bank, monkeypatch):
    """measure_catalogue with background_refit: the second fit sees the data plus the
    model's level (a forced +0.5 per pixel raises the flux; 0 leaves the rows bit for bit
    those of a single fit, as does background_refit=False)."""
    import lensmc.pipeline.group_measurement as group_measurement

    _, psf, exposures = setup
    catalogue = Table({"OBJECT_ID": [1], "X": [float(C)], "Y": [float(C)]})

    def run(refit):
        return measure_catalogue([exposures[0]], [PSFInput(image=psf, oversampling=3)],
                                 catalogue, measure_config=fast_map(), bank=bank,
                                 config=PipelineConfig(background_refit=refit),
                                 progress=False)

    single = run(False)
    found = []
    real = group_measurement.model_background

    def spy(*args, **kwargs):
        found.append(real(*args, **kwargs))
        return found[-1]

    monkeypatch.setattr(group_measurement, "model_background", spy)
    corrected = run(True)
    # The level the median took from this galaxy: a few hundredths of sigma.
    assert len(found) == 1 and 0.01 < found[0][0] < 0.2
    assert corrected["FLUX"][0] > single["FLUX"][0]
    monkeypatch.setattr(group_measurement, "model_background", lambda *a, **k: [0.5])
    raised = run(True)
    assert raised["FLUX"][0] > single["FLUX"][0] + 20.0
    monkeypatch.setattr(group_measurement, "model_background", lambda *a, **k: [0.0])
    unchanged = run(True)
    for column in ("G1", "G2", "FLUX", "RE"):
        assert unchanged[column][0] == single[column][0]
