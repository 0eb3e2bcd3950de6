"""measure_group through the Python API: determinism, accuracy against GalSim, joint fits,
argument errors and flags, and a shape-noise-cancelled shear-bias run.

Conventions (as in test_render_galsim.py): 0.1" square pixels unless stated, stamps of
N = 64 pixels whose nominal centre is the 0-based pixel (N//2, N//2), PSF images oversampled
x3 in the pixel frame, ellipticity (a - b)/(a + b) with the semi-major axis r_e.

* (a) Determinism: the same stamps, seed and ids measured in two fresh Python processes and
  in this one give bit-identical output; another seed or id gives another chain.
* (b) Isolated galaxies drawn by GalSim (the independent truth: its own Sersic profiles,
  transforms, FFTs and pixel response) through a Euclid-like diffraction PSF with
  aberrations, given to both as the same oversampled image: the posterior mean against the
  truth in units of the reported errors, and the MAP-only mode's Laplace errors.
* (c) A joint fit of two overlapping galaxies 0.7" apart, GalSim truth, rotated pixel grid.
* (d) Bad arguments raise InvalidArgumentError naming the argument; damaged data give flags.
* (e) Shear bias m, c from 90°-rotated pairs rendered with our GalaxyRenderer (matched
  model) at several shears, measured with the default MCMC.

Run with ``-s`` to see the measured statistics ("[stats]" lines).
"""

import os
import runpy
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import lensmc
from lensmc.calibration import bias_split, shear_bias
from lensmc.simulation import PSFConfig, diffraction_psf, shear_ellipticity, sheared_size

N = 64
OVERSAMPLING = 3
PIXEL = 0.1
SQUARE = np.array([[PIXEL, 0.0], [0.0, PIXEL]])
FLAGS = lensmc.MEASUREMENT_FLAGS
#: Flags that mean the measurement failed; the others are information or goodness of fit.
SERIOUS = (FLAGS["NO_DATA"] | FLAGS["OPTIMISER_FAILED"] | FLAGS["SAMPLER_FAILED"]
           | FLAGS["NON_FINITE"] | FLAGS["LOW_ACCEPTANCE"] | FLAGS["AT_PRIOR_BOUND"])


def stats(label, values):
    values = np.asarray(values)
    print(f"\n[stats] {label}: n {values.size} mean {values.mean():+.3f} "
          f"rms {np.sqrt(np.mean(values**2)):.3f} max|x| {np.abs(values).max():.2f}")


@pytest.fixture(scope="module")
def euclid_psf():
    """The library's Euclid-like diffraction PSF (1.2 m, obscured, 3 spiders, 650-950 nm),
    with isophote ellipticity (0.03, 0.01) so that PSF leakage would show in c."""
    return diffraction_psf(PSFConfig(), 0.03, 0.01, PIXEL)


@pytest.fixture(scope="module")
def convolver(euclid_psf):
    return lensmc.PSFConvolver(euclid_psf.image, stamp_size=N, oversampling=OVERSAMPLING)


def galaxy_image(renderer, e1, e2, re, du, dv, bulge_fraction):
    disc, bulge = renderer.render(e1=e1, e2=e2, re=re, du=du, dv=dv)
    return (1.0 - bulge_fraction) * disc + bulge_fraction * bulge


def scale_to_snr(image, snr, sigma=1.0):
    """`image` scaled so that sqrt(sum(model^2)) / sigma = snr (the optimal SNR)."""
    return image * (snr * sigma / np.sqrt(np.sum(image**2)))


# ---------------------------------------------------------------------------------------
# (a) Determinism across processes.

#: Measures every case of a stamps file; run as a script it writes the results to a file.
#: The same file is run in this process (runpy), so the code is the same everywhere.
WORKER = textwrap.dedent('''
    import sys
    import numpy as np
    import lensmc

    def measure_all(path):
        """{case/object/field: array} for every case in the .npz at `path`."""
        f = np.load(path)
        bank = lensmc.TemplateBank()
        out = {}
        for case in [str(c) for c in f["cases"]]:
            n_exp = int(f[case + "/n_exposures"])
            exposures = []
            for e in range(n_exp):
                key = f"{case}/{e}/"
                conv = lensmc.PSFConvolver(f[key + "psf"], stamp_size=f[key + "data"].shape[0])
                exposures.append(lensmc.Exposure(f[key + "data"], f[key + "weight"], conv,
                                                 f[key + "jacobian"], f[key + "positions"]))
            config = lensmc.MeasureConfig()
            config.seed = int(f[case + "/seed"])
            config.keep_chain = True
            config.map_only = bool(f[case + "/map_only"])
            ids = [int(i) for i in f[case + "/ids"]]
            for k, result in enumerate(lensmc.measure_group(exposures, ids, bank, config)):
                for name, value in result.items():
                    out[f"{case}/{k}/{name}"] = np.asarray(value)
        return out

    def warm_up():
        """Other work first: other FFT sizes planned, other heap layout, other streams."""
        y, x = np.indices((45, 45)) - 22
        psf = np.exp(-0.5 * (x**2 + y**2) / 4.0)
        conv = lensmc.PSFConvolver(psf / psf.sum(), stamp_size=48)
        rng = np.random.default_rng(99)
        data = rng.normal(size=(48, 48))
        exposure = lensmc.Exposure(data, np.ones((48, 48)), conv, [[0.1, 0], [0, 0.1]], [(24, 24)])
        config = lensmc.MeasureConfig()
        config.seed = 5
        lensmc.measure_group([exposure], [3], lensmc.TemplateBank(), config)

    if __name__ == "__main__":
        stamps, output = sys.argv[1], sys.argv[2]
        if "--warm-up" in sys.argv:
            warm_up()
        np.savez(output, **measure_all(stamps))
''')


@pytest.fixture(scope="module")
def determinism_stamps(tmp_path_factory, bank, euclid_psf, convolver):
    """Three cases: one galaxy in two exposures (uniform weight, so Fourier-space sums, and
    a partly masked one, so pixel sums), a pair of overlapping galaxies (joint fit), and the
    single galaxy in MAP-only mode."""
    rng = np.random.default_rng(20240)
    psf = euclid_psf.image
    single = scale_to_snr(galaxy_image(lensmc.GalaxyRenderer(bank, convolver, SQUARE),
                                       0.21, -0.13, 0.27, 0.013, -0.021, 0.2), 40.0)
    masked_weight = np.ones((N, N))
    masked_weight[5:15, 40:60] = 0.0
    second = single + rng.normal(size=(N, N))
    second[masked_weight == 0] = np.nan
    offsets = [(-0.35, 0.05), (0.35, -0.05)]
    pair = sum(scale_to_snr(galaxy_image(lensmc.GalaxyRenderer(bank, convolver, SQUARE, offset=o),
                                         e1, e2, 0.25, 0.0, 0.0, 0.1), 60.0)
               for o, (e1, e2) in zip(offsets, [(0.3, 0.1), (-0.2, 0.25)]))
    positions = [(N // 2 + du / PIXEL, N // 2 + dv / PIXEL) for du, dv in offsets]
    arrays = {"cases": np.array(["single", "pair", "map"])}

    def exposure(case, e, data, weight, pos):
        arrays.update({f"{case}/{e}/data": data, f"{case}/{e}/weight": weight,
                       f"{case}/{e}/psf": psf, f"{case}/{e}/jacobian": SQUARE,
                       f"{case}/{e}/positions": np.array(pos, dtype=float)})

    first = single + rng.normal(size=(N, N))
    for case in ("single", "map"):
        exposure(case, 0, first, np.ones((N, N)), [(N // 2, N // 2)])
        exposure(case, 1, second, masked_weight, [(N // 2, N // 2)])
        arrays.update({f"{case}/n_exposures": 2, f"{case}/ids": [4242], f"{case}/seed": 77,
                       f"{case}/map_only": case == "map"})
    exposure("pair", 0, pair + rng.normal(size=(N, N)), np.ones((N, N)), positions)
    arrays.update({"pair/n_exposures": 1, "pair/ids": [901, 902], "pair/seed": 77,
                   "pair/map_only": False})
    path = tmp_path_factory.mktemp("determinism") / "stamps.npz"
    np.savez(path, **arrays)
    script = path.parent / "worker.py"
    script.write_text(WORKER)
    return path, script


def assert_bit_identical(a, b, label):
    assert sorted(a) == sorted(b), label
    different = [key for key in a
                 if a[key].dtype != b[key].dtype or a[key].shape != b[key].shape
                 or a[key].tobytes() != b[key].tobytes()]
    assert not different, f"{label}: fields differ: {different}"


def test_measurement_is_bit_identical_across_processes(determinism_stamps, tmp_path):
    """Two fresh interpreters (one doing other measurements first), this process and two
    threads of it running at once give the same bits in every output field, chains
    included."""
    stamps, script = determinism_stamps
    results = []
    for k, extra in enumerate(([], ["--warm-up"])):
        output = tmp_path / f"out{k}.npz"
        env = dict(os.environ, PYTHONHASHSEED=str(k + 1))
        run = subprocess.run([sys.executable, str(script), str(stamps), str(output), *extra],
                             capture_output=True, text=True, timeout=120, env=env)
        assert run.returncode == 0, run.stderr
        with np.load(output) as f:
            results.append({key: f[key] for key in f.files})
    measure_all = runpy.run_path(str(script))["measure_all"]
    here = measure_all(stamps)
    with ThreadPoolExecutor(2) as pool:  # concurrently in threads (measure_group drops the GIL)
        threaded = list(pool.map(measure_all, [stamps, stamps]))
    assert len(here) > 0
    assert here["single/0/chain"].shape == (200, 5)
    assert here["pair/0/chain"].shape == (200, 7)
    assert np.isfinite(here["single/0/e1"]) and np.isfinite(here["pair/1/e1"])
    assert_bit_identical(results[0], results[1], "process 1 vs process 2 (warmed up)")
    assert_bit_identical(results[0], here, "process 1 vs this process")
    for k, result in enumerate(threaded):
        assert_bit_identical(here, result, f"this process vs thread {k + 1}")


def test_other_seed_or_id_gives_another_chain(determinism_stamps):
    stamps, _ = determinism_stamps
    f = np.load(stamps)
    conv = lensmc.PSFConvolver(f["single/0/psf"], stamp_size=N)
    exposure = lensmc.Exposure(f["single/0/data"], f["single/0/weight"], conv, SQUARE,
                               f["single/0/positions"])
    bank = lensmc.TemplateBank()

    def e1(seed, object_id):
        config = lensmc.MeasureConfig()
        config.seed = seed
        return lensmc.measure_group([exposure], [object_id], bank, config)[0]["e1"]

    reference = e1(77, 4242)
    assert e1(77, 4242) == reference
    assert e1(78, 4242) != reference
    assert e1(77, 4243) != reference


# ---------------------------------------------------------------------------------------
# (b) GalSim truth: posterior means within their errors.


class GalSimTruth:
    """GalSim twins of our galaxies through one oversampled pixel-frame PSF image (see
    test_render_galsim.py), drawn periodically on N x N stamps like our renders."""

    def __init__(self, galsim, psf, jacobian, config):
        self.galsim = galsim
        self.jacobian = np.asarray(jacobian)
        self.config = config
        # Accurate enough that GalSim's approximations sit far below the pixel noise at
        # SNR 300 (Lanczos(15): 3e-5 of the peak against our render; the noise is ~1e-2).
        self.gsparams = galsim.GSParams(folding_threshold=1e-4, maxk_threshold=1e-5,
                                        maximum_fft_size=16384)
        wcs = galsim.JacobianWCS(*(self.jacobian / OVERSAMPLING).ravel())
        self.psf = galsim.InterpolatedImage(galsim.Image(psf, wcs=wcs),
                                            x_interpolant=galsim.Lanczos(15, conserve_dc=False),
                                            pad_factor=8, gsparams=self.gsparams)

    def galaxy(self, e1, e2, re, du, dv, bulge_fraction):
        galsim, c = self.galsim, self.config
        disc = galsim.Sersic(n=1, scale_radius=re, trunc=c.disc_truncation * re,
                             gsparams=self.gsparams)
        n, b = c.bulge_sersic_index, c.bulge_sersic_b
        rh = c.bulge_size_ratio * re
        bulge = galsim.Sersic(n=n, scale_radius=rh / b**n, trunc=c.bulge_truncation * rh,
                              gsparams=self.gsparams)
        e = np.hypot(e1, e2)
        profile = galsim.Add([(1.0 - bulge_fraction) * disc, bulge_fraction * bulge])
        return profile.shear(g1=e1, g2=e2).dilate(np.sqrt((1 - e) / (1 + e))).shift(du, dv)

    def draw(self, galaxies):
        """Sum of unit-flux-times-flux galaxies [(flux, (e1, e2, re, du, dv, bf)), ...]."""
        galsim = self.galsim
        profile = galsim.Add([flux * self.galaxy(*params) for flux, params in galaxies])
        image = galsim.ImageD(galsim.BoundsI(1 - N, 2 * N, 1 - N, 2 * N),
                              wcs=galsim.JacobianWCS(*self.jacobian.ravel()))
        galsim.Convolve(profile, self.psf, gsparams=self.gsparams).drawImage(
            image=image, method="auto", center=galsim.PositionD(N // 2 + 1, N // 2 + 1))
        return image.array.reshape(3, N, 3, N).sum(axis=(0, 2))


@pytest.fixture(scope="module")
def galsim():
    return pytest.importorskip("galsim")


@pytest.fixture(scope="module")
def optical_psf(galsim):
    """A Euclid-like optical PSF (800 nm, 1.2 m, 0.3 obscuration, 3 struts, coma and
    astigmatism), oversampled x3 in 0.1" pixels, unit sum."""
    psf = galsim.OpticalPSF(lam=800.0, diam=1.2, obscuration=0.3, nstruts=3, strut_thick=0.02,
                            coma1=0.08, coma2=-0.05, astig1=0.04, astig2=0.08,
                            scale_unit=galsim.arcsec)
    image = psf.drawImage(nx=95, ny=95, scale=PIXEL / OVERSAMPLING, method="no_pixel").array
    return image / image.sum()


#: Number of isolated GalSim galaxies, and their SNRs (cycled).
N_ISOLATED = 20
ISOLATED_SNR = (100.0, 200.0, 300.0)


def test_isolated_galsim_galaxies_within_errors(galsim, optical_psf, bank):
    """Posterior means (default MCMC) and MAPs of bright isolated galaxies drawn by GalSim
    land on the truth within their errors.

    Bounds, derived rather than fitted to this sampler:

    * MAP with Laplace errors. At SNR >= 100 the posterior of (e1, e2) is close to Gaussian,
      so the pulls are N(0, 1): the rms of n = 40 pulls has standard error 1/sqrt(2n) = 0.11
      and the mean 1/sqrt(n) = 0.16. Bounds at 3 standard errors: 0.66 < rms < 1.34,
      |mean| < 0.47; none beyond 4 sigma.
    * Chain mean with chain errors. 200 kept samples of a random-walk Metropolis chain in 5
      dimensions (tau ~ 10-20) hold ESS ~ 10-20. The chain's variance then rests on ~ESS
      independent values, so (mean - truth) / sigma_chain is close to Student's t with ~ESS
      degrees of freedom (variance nu/(nu - 2)), inflated by the Monte Carlo error of the mean
      (factor 1 + 1/ESS): rms 1.08 (ESS 20) to 1.17 (ESS 10), 1.22 at ESS 8. With the t's
      kurtosis (~4) the rms of 40 pulls has a standard error ~ rms sqrt(3/(4n)) = 0.16.
      Bounds: 0.7 < rms < 1.22 + 3 x 0.16 = 1.7, |mean| < 3 rms / sqrt(n), at most one pull
      beyond 4 (P(|t_10| > 4) = 0.0025 per pull).
    * Chain variance against the Laplace variance: an ideal chain's variance scatters by
      sqrt(2/ESS) ~ 0.4 per object, so the median of 40 ratios has a standard error ~0.08,
      and a correlated chain of 200 underestimates its variance by ~tau/200 ~ 0.1: median
      ratio within 0.9 +- 3 x 0.08 -> (0.65, 1.15), widened to (0.6, 1.3) for the spread of
      tau between objects.
    * At most 2 BAD_FIT flags: the F-test at alpha = 0.01 flags 1% of good fits, and
      P(>= 3 of 20) = 0.001.
    """
    start = time.perf_counter()
    truth_renderer = GalSimTruth(galsim, optical_psf, SQUARE, bank.config)
    conv = lensmc.PSFConvolver(optical_psf, stamp_size=N)
    rng = np.random.default_rng(31415)
    mcmc = lensmc.MeasureConfig()
    mcmc.seed = 2718
    laplace = lensmc.MeasureConfig()
    laplace.seed = 2718
    laplace.map_only = True
    pulls_chain, pulls_map, ratios, ess, snr_error, re_error, flux_error = ([] for _ in range(7))
    bad_fits = 0
    for k in range(N_ISOLATED):
        snr = ISOLATED_SNR[k % len(ISOLATED_SNR)]
        modulus, angle = 0.5 * np.sqrt(rng.uniform()), np.pi * rng.uniform()
        params = (modulus * np.cos(2 * angle), modulus * np.sin(2 * angle),
                  rng.uniform(0.2, 0.35), *rng.uniform(-0.03, 0.03, 2), rng.uniform(0.0, 0.3))
        unit = truth_renderer.draw([(1.0, params)])
        flux = snr / np.sqrt(np.sum(unit**2))
        data = flux * unit + rng.normal(size=(N, N))
        exposure = lensmc.Exposure(data, np.ones((N, N)), conv, SQUARE, [(N // 2, N // 2)])
        chain = lensmc.measure_group([exposure], [1000 + k], bank, mcmc)[0]
        peak = lensmc.measure_group([exposure], [1000 + k], bank, laplace)[0]
        for r in (chain, peak):
            assert r["flags"] & SERIOUS == 0, f"galaxy {k}: flags {r['flags']:#x}"
            assert np.isfinite([r["e1"], r["e2"], r["re"], r["flux"], r["e_var"]]).all()
        bad_fits += bool(chain["flags"] & FLAGS["BAD_FIT"])
        for c, name in enumerate(("e1", "e2")):
            pulls_chain.append((chain[name] - params[c]) / np.sqrt(chain["e_covariance"][c, c]))
            pulls_map.append((peak[name] - params[c]) / np.sqrt(peak["e_covariance"][c, c]))
            ratios.append(chain["e_covariance"][c, c] / peak["e_covariance"][c, c])
        ess.append(min(chain["effective_samples"][:2]))
        snr_error.append(chain["snr"] / snr - 1.0)
        re_error.append(chain["re"] / params[2] - 1.0)
        flux_error.append(chain["flux"] / flux - 1.0)
    stats("GalSim isolated: pulls, chain mean / chain sigma", pulls_chain)
    stats("GalSim isolated: pulls, MAP / Laplace sigma", pulls_map)
    print(f"[stats] chain var / Laplace var: median {np.median(ratios):.3f}; ESS(e) median "
          f"{np.median(ess):.1f} min {np.min(ess):.1f}; SNR/true - 1 median "
          f"{np.median(snr_error):+.4f}; re/true - 1 median {np.median(re_error):+.4f}; "
          f"flux/true - 1 median {np.median(flux_error):+.4f}; BAD_FIT {bad_fits}; "
          f"{time.perf_counter() - start:.1f} s")

    n = len(pulls_map)
    p_map, p_chain = np.asarray(pulls_map), np.asarray(pulls_chain)
    rms_map, rms_chain = np.sqrt(np.mean(p_map**2)), np.sqrt(np.mean(p_chain**2))
    assert abs(p_map.mean()) < 3.0 / np.sqrt(n), "MAP biased"
    assert 1.0 - 3.0 / np.sqrt(2 * n) < rms_map < 1.0 + 3.0 / np.sqrt(2 * n), \
        "Laplace errors do not describe the MAP's scatter"
    assert np.all(np.abs(p_map) < 4.0)
    assert abs(p_chain.mean()) < 3.0 * rms_chain / np.sqrt(n), "posterior mean biased"
    assert 0.7 < rms_chain < 1.7, "chain errors do not describe the chain mean's scatter"
    assert np.sum(np.abs(p_chain) > 4.0) <= 1
    assert 0.6 < np.median(ratios) < 1.3
    assert bad_fits <= 2
    # Size, flux and SNR at these SNRs: a few per cent at most (statistical errors ~1%).
    assert abs(np.median(snr_error)) < 0.05
    assert abs(np.median(re_error)) < 0.05
    assert abs(np.median(flux_error)) < 0.03


# ---------------------------------------------------------------------------------------
# (c) Joint fit of two overlapping galaxies.

#: A pixel grid rotated by 25 degrees on the sky: a wrong (x, y) -> (u, v) mapping of the
#: positions given to Exposure would put the models off their galaxies.
ROTATED = PIXEL * np.array([[np.cos(np.radians(25)), -np.sin(np.radians(25))],
                            [np.sin(np.radians(25)), np.cos(np.radians(25))]])


def test_joint_fit_of_two_overlapping_galaxies(galsim, optical_psf, bank):
    """Two galaxies 0.7" apart (their light overlaps), both positions given to Exposure, are
    measured jointly (14 parameters) and both recovered within errors, in 3 realisations.

    With 14 parameters a 200-sample chain has ESS of a few, so its own sigma is a poor
    yardstick; the errors used are the Laplace sigma of the joint MAP-only fit. The MAP is
    then N(0, 1) in those units: all 12 values within 3.5 sigma (P(fail) = 12 x 4.7e-4). The
    chain mean adds a Monte Carlo error sigma/sqrt(ESS), ~1.15 sigma in all: within 4 of them.
    """
    start = time.perf_counter()
    truth_renderer = GalSimTruth(galsim, optical_psf, ROTATED, bank.config)
    conv = lensmc.PSFConvolver(optical_psf, stamp_size=N)
    rng = np.random.default_rng(777)
    mcmc = lensmc.MeasureConfig()
    mcmc.seed = 11
    laplace = lensmc.MeasureConfig()
    laplace.seed = 11
    laplace.map_only = True
    z_map, z_chain = [], []
    inverse = np.linalg.inv(ROTATED)
    for realisation in range(3):
        angle = np.pi * (realisation / 3.0 + 0.1)
        half = 0.35 * np.array([np.cos(angle), np.sin(angle)])  # arcsec, half of 0.7"
        truths, positions = [], []
        for sign in (-1.0, 1.0):
            modulus, phase = rng.uniform(0.15, 0.45), np.pi * rng.uniform()
            re = rng.uniform(0.22, 0.32)
            unit = truth_renderer.draw([(1.0, (0.0, 0.0, re, 0.0, 0.0, 0.1))])
            flux = 200.0 / np.sqrt(np.sum(unit**2))  # SNR ~ 200 each
            params = (modulus * np.cos(2 * phase), modulus * np.sin(2 * phase), re,
                      *(sign * half), 0.1)
            truths.append((flux, params))
            # Pixel position of the galaxy: the stamp centre plus J^-1 (du, dv).
            positions.append(np.array([N // 2, N // 2]) + inverse @ (sign * half))
        data = truth_renderer.draw(truths) + rng.normal(size=(N, N))
        exposure = lensmc.Exposure(data, np.ones((N, N)), conv, ROTATED, positions)
        ids = [5000 + 2 * realisation, 5001 + 2 * realisation]
        chain = lensmc.measure_group([exposure], ids, bank, mcmc)
        peak = lensmc.measure_group([exposure], ids, bank, laplace)
        assert [r["id"] for r in chain] == ids and [r["id"] for r in peak] == ids
        for (flux, params), c, p in zip(truths, chain, peak):
            for r in (c, p):
                assert r["flags"] & SERIOUS == 0, f"flags {r['flags']:#x}"
                assert r["dof"] == N * N - 14
                assert r["flux"] == pytest.approx(flux, rel=0.1)
                assert r["re"] == pytest.approx(params[2], rel=0.2)
                # Offsets from the given positions: the truth is at them.
                assert abs(r["du"]) < 0.05 and abs(r["dv"]) < 0.05
            for k, name in enumerate(("e1", "e2")):
                sigma = np.sqrt(p["e_covariance"][k, k])
                z_map.append((p[name] - params[k]) / sigma)
                z_chain.append((c[name] - params[k]) / sigma)
    stats("joint fit: MAP / Laplace sigma", z_map)
    stats("joint fit: chain mean / Laplace sigma", z_chain)
    print(f"[stats] joint fit: 3 groups in {time.perf_counter() - start:.1f} s")
    assert np.all(np.abs(z_map) < 3.5)
    assert np.all(np.abs(z_chain) < 4.0)


# ---------------------------------------------------------------------------------------
# (d) Bad arguments raise, damaged data give flags.


@pytest.fixture(scope="module")
def noisy_stamp(bank, convolver):
    """A resolved galaxy at SNR 50 with unit noise."""
    rng = np.random.default_rng(5)
    image = scale_to_snr(galaxy_image(lensmc.GalaxyRenderer(bank, convolver, SQUARE),
                                      0.1, 0.2, 0.3, 0.0, 0.0, 0.1), 50.0)
    return image + rng.normal(size=(N, N))


def fast_config(map_only=True):
    config = lensmc.MeasureConfig()
    config.seed = 1
    config.map_only = map_only
    return config


def measure(bank, convolver, data, weight, ids=(1,), positions=((N // 2, N // 2),),
            map_only=True):
    exposure = lensmc.Exposure(data, weight, convolver, SQUARE, positions)
    return lensmc.measure_group([exposure], list(ids), bank, fast_config(map_only))


@pytest.mark.parametrize("case, name", [
    ("too few ids", "ids"),
    ("too many ids", "ids"),
    ("negative id", "ids"),
    # Caught by Exposure, whose arguments they are.
    ("stamp size", "data: must be a 64x64"),
    ("weight size", "weight: must be a 64x64"),
    ("NaN weight", "exposures[0].weight"),
    ("negative weight", "exposures[0].weight"),
    ("NaN data under positive weight", "exposures[0].data"),
    ("second exposure", "exposures[1].weight"),
    ("positions per exposure", "exposures[1].positions"),
])
def test_bad_arguments_raise_naming_the_argument(case, name, bank, convolver, noisy_stamp):
    weight = np.ones((N, N))
    data = noisy_stamp.copy()
    centre = [(N // 2, N // 2)]
    exposures, ids = None, [1]
    if case == "too few ids":
        positions = [(N // 2 - 4, N // 2), (N // 2 + 4, N // 2)]
    elif case == "too many ids":
        positions, ids = centre, [1, 2]
    else:
        positions = centre
    if case == "negative id":
        ids = [-1]
    with pytest.raises(lensmc.InvalidArgumentError) as error:
        if case == "stamp size":
            data = data[:48, :48]
            weight = weight[:48, :48]
        elif case == "weight size":
            weight = weight[:48, :48]
        elif case == "NaN weight":
            weight[10, 20] = np.nan
        elif case == "negative weight":
            weight[10, 20] = -1.0
        elif case == "NaN data under positive weight":
            data[10, 20] = np.nan
        elif case in ("second exposure", "positions per exposure"):
            bad_weight = weight.copy()
            second_positions = centre
            if case == "second exposure":
                bad_weight[3, 3] = np.inf
            else:
                second_positions = centre * 2
            exposures = [lensmc.Exposure(data, weight, convolver, SQUARE, centre),
                         lensmc.Exposure(data, bad_weight, convolver, SQUARE, second_positions)]
        if exposures is None:
            exposures = [lensmc.Exposure(data, weight, convolver, SQUARE, positions)]
        lensmc.measure_group(exposures, ids, bank, fast_config())
    assert name in str(error.value), f"{case}: message {str(error.value)!r} does not name {name}"
    assert isinstance(error.value, ValueError)


def test_all_weights_zero_is_flagged_no_data(bank, convolver, noisy_stamp):
    for map_only in (True, False):
        [r] = measure(bank, convolver, noisy_stamp, np.zeros((N, N)), map_only=map_only)
        assert r["flags"] & FLAGS["NO_DATA"]
        assert r["weight"] == 0.0 and r["weight_kids"] == 0.0
        assert np.isnan(r["e1"]) and np.isnan(r["e2"])
    # Every object of a group.
    results = measure(bank, convolver, np.full((N, N), np.nan), np.zeros((N, N)), ids=(7, 8),
                      positions=[(N // 2 - 4, N // 2), (N // 2 + 4, N // 2)])
    assert [r["id"] for r in results] == [7, 8]
    assert all(r["flags"] & FLAGS["NO_DATA"] and r["weight"] == 0.0 for r in results)


def test_nan_pixels_under_zero_weight_change_nothing(bank, convolver, noisy_stamp):
    """Masked pixels (weight 0) may hold NaN: the result is the one with any other value
    there, bit for bit, and a normal measurement."""
    weight = np.ones((N, N))
    weight[:12, :] = 0.0               # a masked band along an edge
    weight[N // 2 + 3, N // 2 - 2] = 0.0  # and a masked pixel on the galaxy
    with_nan, with_zero = noisy_stamp.copy(), noisy_stamp.copy()
    with_nan[weight == 0] = np.nan
    with_zero[weight == 0] = 0.0
    for map_only in (True, False):
        [a] = measure(bank, convolver, with_nan, weight, map_only=map_only)
        [b] = measure(bank, convolver, with_zero, weight, map_only=map_only)
        assert a["flags"] & SERIOUS == 0
        assert np.isfinite([a["e1"], a["e2"], a["re"], a["flux"], a["e_var"], a["chi2"]]).all()
        assert a["weight"] > 0
        assert a["dof"] == np.count_nonzero(weight) - 7
        for key in a:
            assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key


def test_noise_only_stamp_gives_flags_or_finite_values(bank, convolver):
    """No galaxy at all: a result, never an exception; NaN only with a flag."""
    data = np.random.default_rng(8).normal(size=(N, N))
    for map_only in (True, False):
        [r] = measure(bank, convolver, data, np.ones((N, N)), map_only=map_only)
        values = np.array([r["e1"], r["e2"], r["weight"]])
        assert np.isfinite(values).all() or r["flags"] != 0
        assert np.isfinite(r["weight"]) and r["weight"] >= 0


def test_map_only_unusable_covariance_is_flagged(bank, convolver):
    """Noise-only stamps and point sources (r_e at its prior bound 0), where the Hessian at
    the optimum is often not negative definite: e_var may be NaN, but then a flag says so
    (the catalogue promises finite E_VAR when FIT_FLAGS = 0)."""
    star = scale_to_snr(galaxy_image(lensmc.GalaxyRenderer(bank, convolver, SQUARE),
                                     0.0, 0.0, 0.0, 0.01, 0.0, 0.0), 100.0)
    unflagged = []
    for k in range(10):
        for name, image in (("noise", 0.0), ("star", star)):
            data = image + np.random.default_rng(k).normal(size=(N, N))
            [r] = measure(bank, convolver, data, np.ones((N, N)), ids=(k + 1,))
            if not np.isfinite(r["e_var"]) and r["flags"] == 0:
                unflagged.append(f"{name} {k}")
    assert not unflagged, f"NaN e_var without a flag: {unflagged}"


# ---------------------------------------------------------------------------------------
# (e) Shear bias of a shape-noise-cancelled run.

#: Shears: |g| alternately 0.07 and 0.1 at 8 orientations, so both components span +-0.1.
SHEARS = [(0.07 if k % 2 == 0 else 0.1) * np.exp(2j * np.pi * (k + 0.5) / 8) for k in range(8)]
PAIRS_PER_SHEAR = 64
SHEAR_SNR = 200.0
#: Intrinsic ellipticity: each component N(0, 0.2), |e| < 0.7.
SIGMA_INTRINSIC = 0.2


def test_shear_bias_of_rotated_pairs(bank, convolver, euclid_psf):
    """m and c consistent with zero for the matched model, through an elliptical PSF.

    Each pair shares size, flux, bulge fraction and position; its intrinsic ellipticities
    are e and -e (galaxies rotated by 90 degrees); the noise is independent. Sheared by g,
    the pair's mean ellipticity is (g - g* e^2) / (1 - g*^2 e^2), not g: the cancellation
    leaves a term ~ |g| |e|^2, which with the measurement noise (sigma_e ~ 0.008 per object
    at SNR 200) sets sigma_m ~ 0.007 for 512 pairs. shear_bias regresses the pair means
    (groups = pair ids) and takes its errors from their scatter. bias_split's measurement
    part (e_hat - e_true_sheared on g) removes the shape noise completely and is checked too.
    """
    start = time.perf_counter()
    renderer = lensmc.GalaxyRenderer(bank, convolver, SQUARE)
    rng = np.random.default_rng(4096)
    jobs = []
    for s, g in enumerate(SHEARS):
        for p in range(PAIRS_PER_SHEAR):
            while True:
                intrinsic = complex(*rng.normal(0.0, SIGMA_INTRINSIC, 2))
                if abs(intrinsic) < 0.7:
                    break
            re, bulge_fraction = rng.uniform(0.2, 0.35), rng.uniform(0.0, 0.3)
            du, dv = rng.uniform(-0.05, 0.05, 2)
            for sign in (1.0, -1.0):
                e_sheared = complex(shear_ellipticity(sign * intrinsic, g))
                re_sheared = float(sheared_size(re, sign * intrinsic, e_sheared))
                image = scale_to_snr(galaxy_image(renderer, e_sheared.real, e_sheared.imag,
                                                  re_sheared, du, dv, bulge_fraction), SHEAR_SNR)
                jobs.append(dict(id=len(jobs) + 1, data=image + rng.normal(size=(N, N)),
                                 g=g, pair=s * PAIRS_PER_SHEAR + p, e_true=e_sheared))
    config = lensmc.MeasureConfig()
    config.seed = 8
    # r_e 0.2" with |e| up to 0.7 reaches the star/galaxy cut on sqrt(ab) (RE_CIRC): a cut
    # that keeps one member of a pair and not the other breaks its shape-noise cancellation,
    # so it is off here (the cut's selection is measured in benchmarks/selection_cuts.py).
    config.star_size_cut = 0.0
    weight = np.ones((N, N))

    def run(job):
        exposure = lensmc.Exposure(job["data"], weight, convolver, SQUARE, [(N // 2, N // 2)])
        return lensmc.measure_group([exposure], [job["id"]], bank, config)[0]

    rendered = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:  # measure_group releases the GIL
        results = list(pool.map(run, jobs))
    measured = time.perf_counter()

    assert len({r["id"] for r in results}) == len(jobs)
    flags = np.array([r["flags"] for r in results])
    assert np.all(flags & SERIOUS == 0), np.unique(flags)
    e = np.array([[r["e1"], r["e2"]] for r in results])
    w = np.array([r["weight"] for r in results])
    assert np.isfinite(e).all() and np.all(w > 0)
    g = np.array([[j["g"].real, j["g"].imag] for j in jobs])
    e_true = np.array([[j["e_true"].real, j["e_true"].imag] for j in jobs])
    pairs = np.array([j["pair"] for j in jobs])
    bias = shear_bias(e, g, w, groups=pairs)
    measurement = bias_split(e, e_true, g, w, groups=pairs).measurement
    sigma_e = np.median(np.sqrt([r["e_var"] for r in results]))
    print(f"\n[stats] shear run: {len(jobs)} galaxies ({len(jobs) // 2} pairs), median sigma_e "
          f"{sigma_e:.4f}; render {rendered - start:.1f} s, measure {measured - rendered:.1f} s "
          f"(2 threads)")
    for label, b in (("shear_bias, pairs", bias), ("bias_split measurement part", measurement)):
        print(f"[stats] {label}: m1 {b.m1:+.4f} +- {b.m1_err:.4f}  m2 {b.m2:+.4f} +- "
              f"{b.m2_err:.4f}  c1 {b.c1:+.5f} +- {b.c1_err:.5f}  c2 {b.c2:+.5f} +- "
              f"{b.c2_err:.5f}  ({b.n_points} points)")
    assert bias.n_points == len(jobs) // 2
    for b in (bias, measurement):
        # Meaningful: sigma_m ~ 0.007 expected (see above); 0.012 leaves room for the
        # noise in the error estimate itself and the draw of shapes.
        assert b.m1_err < 0.012 and b.m2_err < 0.012
        assert abs(b.m1) < 3 * b.m1_err and abs(b.m2) < 3 * b.m2_err
        assert abs(b.c1) < 3 * b.c1_err and abs(b.c2) < 3 * b.c2_err
    assert euclid_psf.e1 > 0.02  # the PSF really is elliptical, so c tests leakage
