"""Rendered stamps against GalSim rendering the same galaxy, PSF, pixel and WCS.

GalSim is the independent truth: it builds the galaxy from its own truncated Sersic tables,
applies shear, dilation and shift in world coordinates, convolves with the PSF and draws
through the image's WCS with the pixel response, all with its own FFT machinery.

How the two descriptions are made to mean the same thing:

* Galaxy. Our ellipticity is (a - b)/(a + b) with the semi-major axis fixed at r_e, which is
  ``shear(g1=e1, g2=e2).dilate(sqrt((1 - |e|)/(1 + |e|)))`` in GalSim. The disc is
  ``Sersic(n=1, scale_radius=re, trunc=4.5 re)``; the bulge exp(-b (r/r_h)^(1/n)) uses the
  approximate b = 2n - 0.331, not GalSim's exact b_n, hence ``scale_radius = r_h / b^n``.
  GalSim normalises truncated profiles to unit flux after truncation, as we do.
* Position. Our nominal centre is 0-based pixel (N//2, N//2), GalSim's ``center`` 1-based.
* WCS. The Jacobian [[du/dx, du/dy], [dv/dx, dv/dy]] is ``galsim.JacobianWCS`` as is.
* PSF. Ours is an oversampled image in *pixel* coordinates. Giving GalSim the same array
  with the WCS J/3 (one oversampled pixel is a third of a native pixel, mapped by J) makes
  its InterpolatedImage the same PSF mapped into world coordinates, so both act in pixel
  coordinates whatever J is. The renderer takes the DFT of the samples, i.e. it treats the
  image as band-limited (sinc-interpolated). GalSim's Lanczos kernels are not flat in the
  pass band (ripple ~ 1/n^2: 2e-4 of the peak for n = 7), so the truth uses Lanczos(127);
  and its k-space interpolation with the default pad_factor = 4 leaves faint ghosts of the
  PSF 4 x 95 oversampled pixels away, which moved chi by 1.4e-4 on a 256-pixel stamp, so
  the truth pads by 8.
* Pixel response. ``method='auto'`` convolves with the pixel of the image's WCS, i.e. the
  unit square of pixel coordinates mapped by J: the top-hat the renderer applies.
* Periodicity. A render is one inverse FFT, hence periodic over the stamp: flux beyond an
  edge (PSF wings, large galaxies) wraps round. The truth is drawn on 3 x 3 stamps centred
  on the real one and folded back, which is what wrap-around means; it also makes the
  total flux of the truth 1 instead of the flux that happens to land on one stamp.

Worst values measured over the grid (Gaussian and optical PSF, |e| up to 0.8, r_e from
0.05" to 2", six Jacobians, sub-pixel offsets, disc and bulge), required 1e-4 / 1e-3 / 1e-4:

================================  ==========  ===================  ==================
comparison                        total flux  max |diff| / peak    chi (moments)
================================  ==========  ===================  ==================
every frequency, image PSF        1.0e-7      1.1e-6               4.9e-6
default support cut, image PSF    1.0e-7      1.1e-6               4.0e-5 (bulge)
every frequency, analytic PSF     6e-9        5.4e-9               3.7e-7
================================  ==========  ===================  ==================

With the image PSF the truth's interpolant dominates; against GalSim's continuous Gaussian
(test_sampled_psf_matches_continuous_gaussian) the renderer's own error shows. TOLERANCES
keeps a margin of about 10 over these, except where that would exceed the requirement.
Run with ``-s`` to print the worst values of a run.
"""

import numpy as np
import pytest

import lensmc

galsim = pytest.importorskip("galsim")

OVERSAMPLING = 3
#: Odd, so centred on its central pixel; 95 < 3 x 32 so that it fits the model grid of the
#: smallest stamp without wrapping onto itself.
PSF_SIZE = 95
STAMP_SIZES = (32, 64, 128, 256, 384)

#: Tolerances (total flux, max |pixel difference| / peak, chi) of the comparisons with
#: GalSim, by kind of comparison; the requirement is (1e-4, 1e-3, 1e-4).
TOLERANCES = {
    # Every model frequency against the interpolated-image truth: about 10 x the worst
    # values measured, which the truth's Lanczos interpolant dominates.
    "exact": (1e-6, 1e-5, 5e-5),
    # The default support threshold (1e-6) drops PSF frequencies that change a point-like
    # source's pixels by only ~1e-7 of the peak, but unweighted moments weight those
    # high-frequency ripples by r^2 out to the stamp's edge: chi moves by up to 4e-5 on a
    # 128-pixel stamp. So chi is held to the requirement itself here.
    "default": (1e-6, 1e-5, 1e-4),
    # Against a continuous Gaussian PSF, no interpolant in the truth: the renderer's own
    # error, measured 6e-9 / 5.4e-9 / 3.7e-7 at worst.
    "analytic": (1e-7, 5e-8, 3e-6),
}

#: Tight enough that GalSim's own approximations sit far below the tolerances.
GSPARAMS = galsim.GSParams(folding_threshold=1e-5, maxk_threshold=1e-7, kvalue_accuracy=1e-9,
                           xvalue_accuracy=1e-9, maximum_fft_size=16384)
TRUTH_INTERPOLANT = galsim.Lanczos(127, conserve_dc=False)
PAD_FACTOR = 8


def rotation(degrees, scale=0.1):
    """Jacobian of square pixels of `scale` arcsec rotated by `degrees` on the sky."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return scale * np.array([[c, -s], [s, c]])


JACOBIANS = {
    "square": np.array([[0.1, 0.0], [0.0, 0.1]]),
    "rotated": rotation(30.0),
    # East to the right (RA increasing with x): a mirrored sky, det J < 0.
    "flipped": np.array([[-0.1, 0.0], [0.0, 0.1]]),
    "sheared": np.array([[0.1, 0.015], [-0.02, 0.095]]),
    "rectangular": np.array([[0.12, 0.0], [0.0, 0.085]]),
    "general": np.array([[-0.093, 0.031], [0.027, 0.104]]),
}

# Galaxies: (component, r_e arcsec, |e|, position angle deg, du, dv arcsec). Offsets are
# sub-pixel and in every direction; the bulge one is 0.15 r_e, i.e. smaller than a pixel.
GALAXIES = [
    ("disc", 0.05, 0.0, 0.0, 0.013, -0.031),
    ("disc", 0.1, 0.8, 30.0, -0.047, 0.021),
    ("disc", 0.3, 0.5, 110.0, 0.031, 0.044),
    ("disc", 0.7, 0.3, -60.0, -0.02, -0.07),
    ("bulge", 0.4, 0.6, 75.0, 0.008, -0.052),
    ("disc", 0.15, 0.8, 160.0, 0.0, 0.0),
]


def grid():
    """Every PSF with every Jacobian, two galaxies each, cycling through GALAXIES, plus a
    few large galaxies on 256- and 384-pixel stamps (few: they dominate the run time)."""
    cases = []
    for p, psf in enumerate(("gaussian", "optical")):
        for j, jac in enumerate(JACOBIANS):
            for g in range(2):
                galaxy = GALAXIES[(2 * j + g + 3 * p) % len(GALAXIES)]
                cases.append(pytest.param(psf, jac, galaxy, id=f"{psf}-{jac}-{galaxy[0]}"
                                          f"-re{galaxy[1]}-e{galaxy[2]}"))
    cases.append(pytest.param("optical", "flipped", ("disc", 1.2, 0.7, -80.0, 0.04, 0.06),
                              id="optical-flipped-disc-re1.2-e0.7"))
    cases.append(pytest.param("gaussian", "square", ("disc", 2.0, 0.8, 20.0, 0.03, -0.01),
                              id="gaussian-square-disc-re2.0-e0.8"))
    cases.append(pytest.param("optical", "general", ("disc", 2.0, 0.4, 135.0, -0.05, 0.02),
                              id="optical-general-disc-re2.0-e0.4"))
    return cases


def stamp_size(re, jacobian):
    """Smallest standard stamp of at least 18 r_e along the pixel grid's finest direction."""
    finest = np.linalg.svd(jacobian, compute_uv=False).min()
    return next(n for n in STAMP_SIZES if n >= 18.0 * re / finest)


def ellipticity(e, angle):
    """(e1, e2) of modulus `e` with the major axis at `angle` degrees from u towards v."""
    phase = 2.0 * np.radians(angle)
    return e * np.cos(phase), e * np.sin(phase)


def galsim_galaxy(component, re, e1, e2, du, dv, config):
    """The GalSim twin of our truncated, unit-flux disc or bulge (see the module notes)."""
    if component == "disc":
        profile = galsim.Sersic(n=1, scale_radius=re, trunc=config.disc_truncation * re,
                                gsparams=GSPARAMS)
    else:
        n, b = config.bulge_sersic_index, config.bulge_sersic_b
        rh = config.bulge_size_ratio * re
        profile = galsim.Sersic(n=n, scale_radius=rh / b**n, trunc=config.bulge_truncation * rh,
                                gsparams=GSPARAMS)
    e = np.hypot(e1, e2)
    return profile.shear(g1=e1, g2=e2).dilate(np.sqrt((1 - e) / (1 + e))).shift(du, dv)


def psf_in_pixel_frame(psf, jacobian):
    """The oversampled pixel-frame PSF image as a GalSim profile in world coordinates."""
    wcs = galsim.JacobianWCS(*(np.asarray(jacobian) / OVERSAMPLING).ravel())
    return galsim.InterpolatedImage(galsim.Image(psf, wcs=wcs), x_interpolant=TRUTH_INTERPOLANT,
                                    pad_factor=PAD_FACTOR, gsparams=GSPARAMS)


def draw_periodic(profile, jacobian, n, pixel_response=True):
    """Draw `profile` on an n x n stamp centred at pixel (n//2, n//2), wrapped periodically.

    The image spans 3 x 3 stamps (1-based bounds 1-n .. 2n), so folding it with a reshape
    puts every pixel onto its position modulo n.
    """
    image = galsim.ImageD(galsim.BoundsI(1 - n, 2 * n, 1 - n, 2 * n),
                          wcs=galsim.JacobianWCS(*np.asarray(jacobian).ravel()))
    profile.drawImage(image=image, method="auto" if pixel_response else "no_pixel",
                      center=galsim.PositionD(n // 2 + 1, n // 2 + 1))
    return image.array.reshape(3, n, 3, n).sum(axis=(0, 2))


def chi(image):
    """Ellipticity (Qxx - Qyy, 2 Qxy) / (Qxx + Qyy) of the unweighted second moments about
    the centroid, in pixel coordinates."""
    y, x = np.indices(image.shape, dtype=np.float64)
    flux = image.sum()
    xc, yc = (image * x).sum() / flux, (image * y).sum() / flux
    qxx = (image * (x - xc) ** 2).sum()
    qyy = (image * (y - yc) ** 2).sum()
    qxy = (image * (x - xc) * (y - yc)).sum()
    return np.array([qxx - qyy, 2.0 * qxy]) / (qxx + qyy)


def compare(ours, truth, worst, kind="exact"):
    """Assert the three agreement criteria of `kind` and record the worst values seen."""
    measured = {
        "flux": abs(ours.sum() - truth.sum()),
        "pixel": np.max(np.abs(ours - truth)) / truth.max(),
        "chi": np.max(np.abs(chi(ours) - chi(truth))),
    }
    for key, value in measured.items():
        worst[kind][key] = max(worst[kind].get(key, 0.0), value)
    for (key, value), tolerance in zip(measured.items(), TOLERANCES[kind]):
        assert value < tolerance, key


@pytest.fixture(scope="module")
def worst():
    """Worst flux, pixel and chi differences of the module's GalSim comparisons, by kind."""
    values = {kind: {} for kind in TOLERANCES}
    yield values
    for kind, criteria in values.items():
        print(f"\nworst vs GalSim ({kind}): "
              + ", ".join(f"{k} {v:.2g}" for k, v in criteria.items()))


def draw_psf(profile, scale):
    """Sample `profile` at the centres of a PSF_SIZE^2 grid of `scale`, normalised to sum 1."""
    array = profile.drawImage(nx=PSF_SIZE, ny=PSF_SIZE, scale=scale, method="no_pixel").array
    return array / array.sum()


#: The Gaussian PSF in pixel units: sigma 0.7 px (0.07" for 0.1" pixels), sheared.
GAUSSIAN_PSF = galsim.Gaussian(sigma=0.7).shear(g1=0.05, g2=-0.03)


@pytest.fixture(scope="module")
def psfs():
    """The two test PSFs, oversampled x3, in pixel units (0.1" pixels).

    gaussian: sigma 0.7 px (0.07"), sheared, so its FT is below 1e-9 at the grid's Nyquist.
    optical: Euclid-like diffraction, 800 nm over a 1.2 m pupil with a 0.3 obscuration:
    band-limited at 0.137"/cycle but with slowly falling wings that the 95-pixel image cuts
    off. Coma along both axes makes it lopsided in x and in y, so a flipped or transposed
    PSF would show (a symmetric PSF hides both).
    """
    optical = galsim.OpticalPSF(lam=800.0, diam=1.2, obscuration=0.3, coma1=0.1, coma2=-0.07,
                                astig2=0.1, scale_unit=galsim.arcsec)
    return {"gaussian": draw_psf(GAUSSIAN_PSF, 1.0 / OVERSAMPLING),
            "optical": draw_psf(optical, 0.1 / OVERSAMPLING)}


def render(bank, psf, jacobian, n, galaxy, pixel_response=True, exact=True):
    """Our render of `galaxy` = (component, re, e1, e2, du, dv): with every model frequency
    (the exact algorithm) or, if not `exact`, with the default support threshold."""
    component, re, e1, e2, du, dv = galaxy
    cut = {"support_threshold": 0.0} if exact else {}
    convolver = lensmc.PSFConvolver(psf, stamp_size=n, pixel_response=pixel_response, **cut)
    renderer = lensmc.GalaxyRenderer(bank, convolver, jacobian=jacobian)
    disc, bulge = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv, components=component)
    return disc if component == "disc" else bulge


@pytest.mark.parametrize("psf_name, jacobian_name, galaxy", grid())
def test_matches_galsim(psf_name, jacobian_name, galaxy, psfs, bank, worst):
    """Flux, pixels and moment ellipticity agree with GalSim's render of the same galaxy,
    both for the exact algorithm and with the default support threshold."""
    component, re, e, angle, du, dv = galaxy
    e1, e2 = ellipticity(e, angle)
    jacobian = JACOBIANS[jacobian_name]
    n = stamp_size(re, jacobian)
    psf = psfs[psf_name]
    profile = galsim.Convolve(galsim_galaxy(component, re, e1, e2, du, dv, bank.config),
                              psf_in_pixel_frame(psf, jacobian), gsparams=GSPARAMS)
    truth = draw_periodic(profile, jacobian, n)
    params = (component, re, e1, e2, du, dv)
    compare(render(bank, psf, jacobian, n, params), truth, worst)
    compare(render(bank, psf, jacobian, n, params, exact=False), truth, worst, kind="default")


@pytest.mark.parametrize("jacobian_name, galaxy", [
    ("general", ("disc", 0.1, 0.6, 50.0, 0.021, -0.034)),
    ("sheared", ("disc", 0.05, 0.8, -35.0, -0.04, 0.012)),
    ("flipped", ("bulge", 0.4, 0.6, 75.0, 0.008, -0.052)),
    ("rectangular", ("disc", 0.7, 0.3, -60.0, -0.02, -0.07)),
], ids=["general-disc", "sheared-small-disc", "flipped-bulge", "rectangular-large-disc"])
def test_sampled_psf_matches_continuous_gaussian(jacobian_name, galaxy, psfs, bank, worst):
    """Samples of a band-limited PSF stand for the continuous PSF itself.

    The truth here is GalSim's analytic Gaussian mapped into pixel coordinates by J (with
    the flux restored, as ``transform`` scales it by det J), not an interpolated image: with
    no interpolant in the truth, the agreement bounds the renderer's own error, and shows
    what the Lanczos(127) truth costs above.
    """
    component, re, e, angle, du, dv = galaxy
    params = (component, re, *ellipticity(e, angle), du, dv)
    jacobian = JACOBIANS[jacobian_name]
    n = stamp_size(re, jacobian)
    psf = GAUSSIAN_PSF.transform(*jacobian.ravel()).withFlux(1.0)
    profile = galsim.Convolve(galsim_galaxy(*params, bank.config), psf, gsparams=GSPARAMS)
    compare(render(bank, psfs["gaussian"], jacobian, n, params),
            draw_periodic(profile, jacobian, n), worst, kind="analytic")


def test_pixel_response(psfs, bank, worst):
    """Without the pixel response the render is GalSim's ``no_pixel`` drawing, and the
    pixel response changes a small galaxy's pixels far beyond the tolerance, so the
    comparisons above do test it."""
    jacobian = JACOBIANS["sheared"]
    galaxy = ("disc", 0.1, *ellipticity(0.5, -20.0), 0.017, 0.029)
    n = stamp_size(galaxy[1], jacobian)
    psf = psfs["optical"]
    profile = galsim.Convolve(galsim_galaxy(*galaxy, bank.config),
                              psf_in_pixel_frame(psf, jacobian), gsparams=GSPARAMS)
    sampled = draw_periodic(profile, jacobian, n, pixel_response=False)
    compare(render(bank, psf, jacobian, n, galaxy, pixel_response=False), sampled, worst)
    # Measured: 5.8e-2 of the peak, thousands of times the pixel tolerance.
    with_pixel = render(bank, psf, jacobian, n, galaxy)
    assert np.max(np.abs(with_pixel - sampled)) / sampled.max() > 1e-2


def test_bulge_plus_disc_matches_galsim_sum(psfs, bank, worst):
    """A bulge+disc galaxy is the flux-weighted sum of the two unit-flux components."""
    jacobian = JACOBIANS["general"]
    re, (e1, e2), du, dv = 0.25, ellipticity(0.4, 10.0), -0.026, 0.038
    n = stamp_size(re, jacobian)
    psf = psfs["optical"]
    convolver = lensmc.PSFConvolver(psf, stamp_size=n, support_threshold=0.0)
    renderer = lensmc.GalaxyRenderer(bank, convolver, jacobian=jacobian)
    disc, bulge = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv)
    galaxy = galsim.Add([
        0.7 * galsim_galaxy("disc", re, e1, e2, du, dv, bank.config),
        0.3 * galsim_galaxy("bulge", re, e1, e2, du, dv, bank.config),
    ])
    profile = galsim.Convolve(galaxy, psf_in_pixel_frame(psf, jacobian), gsparams=GSPARAMS)
    compare(0.7 * disc + 0.3 * bulge, draw_periodic(profile, jacobian, n), worst)


def test_components_render_independently(psfs, bank):
    """Rendering both components at once gives exactly the single-component renders."""
    convolver = lensmc.PSFConvolver(psfs["optical"], stamp_size=32)
    renderer = lensmc.GalaxyRenderer(bank, convolver, jacobian=JACOBIANS["rotated"])
    params = dict(e1=0.3, e2=-0.45, re=0.12, du=0.01, dv=-0.04)
    disc, bulge = renderer.render(**params)
    disc_only, none = renderer.render(**params, components="disc")
    assert none is None
    none, bulge_only = renderer.render(**params, components="bulge")
    assert none is None
    np.testing.assert_array_equal(disc, disc_only)
    np.testing.assert_array_equal(bulge, bulge_only)


def test_separate_bulge_psf(psfs, bank):
    """With a bulge PSF, the disc uses `psf` and the bulge `bulge_psf`, each as if alone.

    A two-PSF convolver keeps the union of both PSFs' Fourier supports, so with a support
    cut the renders would differ from one-PSF renders by the cut; without one they agree to
    rounding.
    """
    jacobian = JACOBIANS["flipped"]
    params = dict(e1=-0.2, e2=0.5, re=0.2, du=-0.03, dv=0.015)
    n = stamp_size(params["re"], jacobian)

    def renderer(psf, bulge_psf=None):
        convolver = lensmc.PSFConvolver(psf, stamp_size=n, bulge_psf=bulge_psf,
                                        support_threshold=0.0)
        return lensmc.GalaxyRenderer(bank, convolver, jacobian=jacobian)

    disc, bulge = renderer(psfs["gaussian"], bulge_psf=psfs["optical"]).render(**params)
    disc_alone, _ = renderer(psfs["gaussian"]).render(**params)
    _, bulge_alone = renderer(psfs["optical"]).render(**params)
    assert np.max(np.abs(disc - disc_alone)) < 1e-14 * disc.max()
    assert np.max(np.abs(bulge - bulge_alone)) < 1e-14 * bulge.max()
    # And the bulge really did change PSF.
    assert np.max(np.abs(bulge - renderer(psfs["gaussian"]).render(**params)[1])) > 1e-3
