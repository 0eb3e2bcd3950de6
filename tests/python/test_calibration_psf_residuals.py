"""PSF-model residuals against the truth (:func:`lensmc.calibration.psf_fits.psf_residuals`):
the pixel-response convention of each model is honoured, in the fine and the native-pixel
comparison, on synthetic Gaussian models with known answers."""

import numpy as np
import pytest

from lensmc import InvalidArgumentError
from lensmc.calibration.psf_fits import psf_residuals

K = 3  # oversampling


def gaussian(sigma, e1=0.0, n=75):
    """An oversampled elliptical Gaussian, sigma in native pixels (ε = e1 along x)."""
    t = (np.arange(n) - n // 2) / K
    x, y = np.meshgrid(t, t)
    a, b = sigma * np.sqrt((1 + e1) / (1 - e1)), sigma * np.sqrt((1 - e1) / (1 + e1))
    image = np.exp(-0.5 * ((x / a) ** 2 + (y / b) ** 2))
    return image / image.sum()


def box(image):
    kernel = np.ones(K) / K
    image = np.apply_along_axis(np.convolve, 0, image, kernel, mode="same")
    return np.apply_along_axis(np.convolve, 1, image, kernel, mode="same")


class Model:
    oversampling = K

    def __init__(self, image, pixel_response):
        self.image, self.pixel_response = image, pixel_response

    def at(self, x, y):
        return self.image


@pytest.mark.parametrize("native", [False, True])
def test_a_model_that_includes_the_pixel_and_says_so_matches_the_truth(native):
    truth = Model(gaussian(0.6, 0.03), pixel_response=True)  # before the pixel
    effective = Model(box(truth.image), pixel_response=False)  # the same PSF, pixel in
    de1, de2, ds = psf_residuals(effective, truth, [10.0, 20.0], [5.0, 5.0], native=native)
    np.testing.assert_allclose(np.concatenate([de1, de2, ds]), 0.0, atol=1e-12)
    # The same images declared without the pixel get it a second time: visibly larger.
    doubled = Model(box(truth.image), pixel_response=True)
    _, _, ds = psf_residuals(doubled, truth, [10.0], [5.0], native=native)
    assert ds[0] > 0.05, ds


def test_native_and_fine_residuals_agree_for_a_well_sampled_psf_and_see_size_and_shape():
    truth = Model(gaussian(3.0), pixel_response=True)
    model = Model(gaussian(3.0 * 1.02, 0.01), pixel_response=True)
    fine = psf_residuals(model, truth, [0.0], [0.0])
    native = psf_residuals(model, truth, [0.0], [0.0], native=True)
    # 2 % wider (a little less with the pixel added to both), ε1 0.01 (diluted likewise).
    assert 0.017 < fine[2][0] < 0.02 and 0.008 < fine[0][0] < 0.0101
    # The native moments' 1.5-pixel weight is narrower than this PSF: of a Gaussian's
    # change in width they see the fraction w² / (σ² + w²).
    from lensmc.calibration.psf_fits import NATIVE_WEIGHT_SIGMA as w

    seen = 0.02 * w ** 2 / (9.0 + 1.0 / 12.0 + w ** 2)
    assert abs(native[2][0] / seen - 1.0) < 0.1, (native[2][0], seen)
    assert 0.001 < native[0][0] < 0.0101
    assert abs(native[1][0]) < 1e-9


def test_mismatched_oversampling_is_refused():
    truth = Model(gaussian(0.6), pixel_response=True)
    other = Model(gaussian(0.6), pixel_response=True)
    other.oversampling = 5
    with pytest.raises(InvalidArgumentError, match="oversampling"):
        psf_residuals(other, truth, [0.0], [0.0])
