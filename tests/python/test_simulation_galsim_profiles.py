"""The GalSim stamp renderer (:mod:`lensmc.simulation.galsim_profiles`) agrees with ours."""

import numpy as np
import pytest

from lensmc.simulation import SimulationConfig, diffraction_psf


@pytest.mark.parametrize("sersic, ratio, bulge_fraction",
                         [(1.0, 0.15, 0.0), (1.0, 0.15, 0.3), (4.0, 0.5, 0.6), (4.0, 0.5, 1.0)])
def test_galsim_renderer_matches_ours(sersic, ratio, bulge_fraction):
    """The optional GalSim renderer draws the same galaxy as ours (pure disc, bulge+disc,
    pure bulge), for the default bulge and for a de Vaucouleurs one (measured: 1.2e-4 of
    the peak at most)."""
    pytest.importorskip("galsim")
    from lensmc import TemplateBank
    from lensmc.simulation.galsim_profiles import GalSimStampRenderer
    from lensmc.simulation.scene import LensMCStampRenderer

    config = SimulationConfig()
    config.galaxy_model.bulge_sersic_index = sersic
    config.galaxy_model.bulge_size_ratio = ratio
    psf = diffraction_psf(config.psf, 0.03, 0.01, 0.1)
    # The simulator draws the paper's model (disc cut at 4.5 r_e) unless told otherwise.
    bank = TemplateBank.preset("paper", bulge_sersic_index=sersic, bulge_size_ratio=ratio)
    jacobian = np.array([[0.1, 0.01], [-0.02, 0.098]])
    args = (64, jacobian, 0.3, -0.2, 0.25, 0.03, -0.04, bulge_fraction)
    ours = LensMCStampRenderer(bank, psf).render(*args)
    theirs = GalSimStampRenderer(psf, config.galaxy_model,
                                 bank.config.bulge_sersic_b).render(*args)
    assert theirs.sum() == pytest.approx(1.0, abs=1e-4)
    assert np.max(np.abs(ours - theirs)) < 5e-4 * ours.max()
