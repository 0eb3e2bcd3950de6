"""Basic behaviour of the Python facade: round trip through the C++ core."""

import numpy as np
import pytest

import lensmc


def gaussian_psf(size=63, sigma=2.0):
    y, x = np.mgrid[:size, :size] - (size - 1) / 2
    psf = np.exp(-0.5 * (x**2 + y**2) / sigma**2)
    return psf / psf.sum()


def test_render_unit_flux_and_centre():
    bank = lensmc.TemplateBank()
    conv = lensmc.PSFConvolver(gaussian_psf(), stamp_size=32)
    renderer = lensmc.GalaxyRenderer(bank, conv)
    disc, bulge = renderer.render(e1=0.3, e2=-0.2, re=0.3)
    assert disc.shape == bulge.shape == (32, 32)
    assert disc.sum() == pytest.approx(1.0, abs=1e-12)
    assert bulge.sum() == pytest.approx(1.0, abs=1e-12)
    y, x = np.mgrid[:32, :32]
    assert (disc * x).sum() == pytest.approx(16.0, abs=1e-6)
    assert (disc * y).sum() == pytest.approx(16.0, abs=1e-6)


def test_version_is_defined_once():
    import importlib.metadata

    assert lensmc.__version__ == importlib.metadata.version("lensmc")
