"""The simulator's PSF that varies across the field (:mod:`lensmc.simulation.psf_field`):
its range of ellipticity and size, the node interpolation against the optical model
computed directly, the truth grid files the measurement reads, and the configuration."""

import numpy as np
import pytest
from astropy.io import fits

from lensmc.errors import InvalidArgumentError
from lensmc.pipeline.psf_models import GridPSFModel, load_psf_model, psf_moments
from lensmc.simulation import SimulationConfig, adaptive_ellipticity, simulate_field
from lensmc.simulation.config import PSFConfig
from lensmc.simulation.psf_field import PSFField, field_zernikes

SIDE = 400


def quick_psf(**changes):
    """The default field model with a short band sampling and a small image (fast)."""
    config = PSFConfig(field_variation="optical", e1=0.0, e2=0.0, n_wavelengths=3, size=63)
    for key, value in changes.items():
        setattr(config, key, value)
    return config


@pytest.fixture(scope="module")
def field():
    return PSFField(quick_psf(field_nodes=3), (SIDE, SIDE), 0.1)


def test_default_field_spans_psf_ellipticities_up_to_about_0_05(field):
    centre = psf_moments(field.at(SIDE / 2 - 0.5, SIDE / 2 - 0.5), 3)
    corners = [psf_moments(field.at(x, y), 3) for x in (0, SIDE - 1) for y in (0, SIDE - 1)]
    edges = [psf_moments(field.at(x, y), 3) for x, y in ((0, SIDE / 2), (SIDE / 2, 0))]
    assert abs(complex(*centre[:2])) < 0.005
    for e1, e2, _ in corners:
        assert 0.035 < abs(complex(e1, e2)) < 0.065, (e1, e2)
    for e1, e2, _ in edges:
        assert 0.008 < abs(complex(e1, e2)) < 0.03, (e1, e2)
    # Field curvature: larger in the corners, by a few per cent.
    growth = [size / centre[2] - 1 for *_, size in corners]
    assert all(0.01 < g < 0.08 for g in growth), growth
    # Astigmatism oriented along the field direction: ε2 of opposite sign in the
    # corners of the other diagonal, the same sign on the same diagonal.
    (a1, a2, _), (b1, b2, _), (c1, c2, _), (d1, d2, _) = corners
    assert np.sign(a2) == np.sign(d2) == -np.sign(b2) == -np.sign(c2)


def test_node_interpolation_matches_the_optical_model_computed_directly():
    field = PSFField(quick_psf(), (SIDE, SIDE), 0.1)  # the default 5 nodes per axis
    for x, y in ((0.17 * SIDE, 0.83 * SIDE), (0.95 * SIDE, 0.4 * SIDE)):
        interpolated = psf_moments(field.at(x, y), 3)
        direct = psf_moments(field.direct(x, y), 3)
        # Reached: |Δε| <= 1.6e-4, |Δσ/σ| <= 7e-5 with 5 nodes (4 nodes: 1.2e-3, 2.7e-3).
        assert abs(interpolated[0] - direct[0]) < 4e-4
        assert abs(interpolated[1] - direct[1]) < 4e-4
        assert abs(interpolated[2] / direct[2] - 1) < 3e-4
        assert abs(field.at(x, y).sum() - 1) < 1e-12


def test_zernike_polynomials_follow_the_configuration():
    config = quick_psf(defocus=(0.01, 0.05), astigmatism=(0.002, -0.003, 0.009),
                       coma=(0.004, 0.001, 0.02))
    z = field_zernikes(config, 0.5, -1.0, offsets=(0.1, 0, 0, 0, 0))
    np.testing.assert_allclose(z, [0.01 + 0.05 * 1.25 + 0.1, -0.003 - 2 * 0.009 * 0.5,
                                   0.002 + 0.009 * (0.25 - 1.0), 0.001 - 0.02,
                                   0.004 + 0.02 * 0.5])


@pytest.fixture(scope="module")
def optical_run(tmp_path_factory):
    config = SimulationConfig()
    config.layout.n_galaxies = 4
    config.layout.n_stars = 5
    config.instrument.n_exposures = 2
    config.instrument.dither = "subpixel"
    config.shear.n_clones = 2
    config.population.star_magnitudes = (18.0, 18.5)
    config.psf = quick_psf(field_nodes=3, exposure_jitter=0.02, grid_spacing=8)
    return simulate_field(config, tmp_path_factory.mktemp("optical"), seed=5)


def test_truth_grids_are_read_by_the_measurement_and_give_the_truth_psf(optical_run):
    truth = optical_run.truth
    grids = sorted({f.psf for f in optical_run.exposures})
    assert [g.name for g in grids] == ["patch000_exp0_psf.fits", "patch000_exp1_psf.fits"]
    for f in optical_run.exposures:
        assert fits.getheader(f.image)["PSFFILE"] == f.psf.name
    models = [load_psf_model(g) for g in grids]
    assert all(isinstance(m, GridPSFModel) for m in models)
    # The images exclude the pixel: the measurement must apply it.
    assert all(m.pixel_response and m.oversampling == 3 for m in models)
    # Each object's PSF_E1/2 is the grid's PSF at its positions, averaged over exposures.
    # (up to the grid's interpolation of the field, small at 8 pixels).
    e = np.mean([[adaptive_ellipticity(m.at(x, y)) for m, x, y in zip(models, xs, ys)]
                 for xs, ys in zip(truth["X"], truth["Y"])], axis=1)
    np.testing.assert_allclose(e[:, 0], truth["PSF_E1"], atol=1e-4)
    np.testing.assert_allclose(e[:, 1], truth["PSF_E2"], atol=1e-4)
    assert np.std(truth["PSF_E2"]) > 3e-3  # it does vary from object to object
    # The exposures' random wavefront offsets make their PSFs differ at one position.
    a, b = (psf_moments(m.at(100.0, 100.0), 3) for m in models)
    assert abs(a[0] - b[0]) + abs(a[1] - b[1]) > 1e-3
    with fits.open(grids[1]) as hdus:
        assert hdus[1].header["OVERSAMP"] == 3 and hdus[1].header["GRIDSTEP"] == 8
        assert hdus[1].data.shape[1:] == (63, 63)


def test_a_star_is_drawn_with_the_psf_at_its_position(optical_run):
    """The brightest star's image is fitted to the noise by the model star drawn through
    the PSF at its position, and not by the same star drawn through the centre's PSF."""
    from astropy.wcs import WCS

    from lensmc import TemplateBank
    from lensmc.simulation.psf_models import PSFImage
    from lensmc.simulation.scene import LensMCStampRenderer
    from lensmc.simulation.wcs import local_jacobians

    truth = optical_run.truth
    f = optical_run.exposures[0]
    model = load_psf_model(f.psf)
    with fits.open(f.image) as hdus:
        header = hdus[0].header
        electrons = (hdus[0].data.astype(np.float64) - header["BIAS"] - header["SKY"]) \
            * header["GAIN"]
    stars = np.flatnonzero(truth["IS_STAR"] & (truth["CLONE_ID"] == 0))
    star = stars[np.argmin(truth["MAG"][stars])]
    x, y = truth["X"][star][0], truth["Y"][star][0]
    ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
    n = 32
    stamp = electrons[iy - n // 2:iy + n // 2, ix - n // 2:ix + n // 2]
    jacobian = local_jacobians(WCS(header), np.array([x]), np.array([y]))[0]
    du, dv = jacobian @ np.array([x - ix, y - iy])
    centre_psf = model.at(*(np.array(electrons.shape[::-1]) / 2.0))
    renderer = LensMCStampRenderer(TemplateBank(), PSFImage(centre_psf, 3, 0.0, 0.0, "file"))
    sky = (header["SKYRATE"] + header["DARK"]) * header["EXPTIME"]
    chi2 = []
    for psf in (model.at(x, y), centre_psf):
        unit = renderer.render(n, jacobian, 0.0, 0.0, 0.0, du, dv, 0.0, psf)
        flux = (unit * stamp).sum() / (unit * unit).sum()
        variance = sky + header["RDNOISE"] ** 2 + np.maximum(flux * unit, 0.0)
        chi2.append(float(((stamp - flux * unit) ** 2 / variance).mean()))
    own, centre = chi2
    print(f"\n[stats] star chi2 per pixel: own PSF {own:.3f}, centre PSF {centre:.3f}")
    assert own < 1.5, chi2
    assert centre > own + 0.2, chi2


def test_configuration_of_the_field_variation():
    config = SimulationConfig()
    assert config.psf.field_variation == "none"  # the default leaves existing runs alone
    for change, name in (({"field_variation": "zonal"}, "psf.field_variation"),
                         ({"field_variation": "optical", "file": "psf.fits"},
                          "psf.field_variation"),
                         ({"defocus": (0.0,)}, "psf.defocus"),
                         ({"coma": (0.0, 0.0, 2.0)}, "psf.coma"),
                         ({"exposure_jitter": -0.1}, "psf.exposure_jitter"),
                         ({"field_nodes": 1}, "psf.field_nodes"),
                         ({"grid_spacing": 2}, "psf.grid_spacing")):
        bad = PSFConfig(**change)
        with pytest.raises(InvalidArgumentError, match=name.replace(".", r"\.")):
            bad.validate()
    # Round trip through the JSON form.
    config.psf.field_variation = "optical"
    config.psf.coma = (0.0, 0.01, 0.03)
    again = SimulationConfig.from_dict(config.to_dict())
    assert again.psf.field_variation == "optical" and again.psf.coma == (0.0, 0.01, 0.03)
