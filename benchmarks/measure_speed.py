"""Shape-measurement speed and accuracy: our lensmc against the published LensMC 25.10.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    .venv/bin/python benchmarks/measure_speed.py            # default set (200 galaxies)
    .venv/bin/python benchmarks/measure_speed.py --quick    # 20 galaxies
    .venv/bin/python benchmarks/measure_speed.py --n 100 --skip-cpp

One run does:

1. **Simulate** (GalSim, the independent truth renderer) ``--n`` isolated bulge+disc galaxies,
   each on its own 384 x 384 px image at 0.1"/px with uniform Gaussian noise of known sigma:
   disc = exponential (Sersic n=1, scale radius r_e) truncated at 4.5 r_e; bulge = Sersic n=1
   with half-light radius r_h = 0.15 r_e using b = 2n - 0.331 (scale radius r_h / b), truncated
   at 4.5 r_h; ellipticity e = (a-b)/(a+b) applied as ``shear(e).dilate(sqrt((1-|e|)/(1+|e|)))``
   so that r_e is the semi-major axis; then a shear g; convolved with an Airy PSF
   (lambda = 800 nm, D = 1.2 m, obscuration 0.3) and the pixel (``method='auto'``).
   The galaxies come in 90-degree-rotated pairs (intrinsic e and -e, same size, bulge fraction,
   SNR and shear) for shape-noise cancellation; each pair has its own shear of modulus
   ``--gmag`` (0.02) at a random angle, so that m and c can be regressed. Sizes: 30% with
   r_e uniform in [0.11, 0.16]", the rest log-uniform in [0.16, 0.6]"; bulge fraction uniform in
   [0, 0.5]; intrinsic e1, e2 Gaussian with sigma 0.25 (|e| < 0.8); optimal SNR
   (sqrt(sum p^2)/sigma x flux) log-uniform in [10, 400]; sub-pixel positions uniform.
   The images and the truth go to ``build/bench-measure/sims_*.npz`` (reused when present).
   The fitting PSF is the same Airy drawn x3 oversampled with ``method='no_pixel'`` on an even
   1152 px array with its centre at pixel [576, 576] (the N/2 convention): the published code
   gets the whole array; ours gets the central 3S x 3S crop for stamp size S (renormalised, with
   ``centre=(3S/2, 3S/2)``) -- the published code chops its PSF the same way to each model size.
2. **Ours**: a stamp of S px around the nominal pixel (rule below), uniform weight 1/sigma^2,
   ``Exposure`` + ``measure_group`` with the default ``MeasureConfig`` (pre-optimisation, then
   MCMC 500 burn-in + 200 kept) and with ``map_only=True``; one thread; each object timed with
   ``time.perf_counter`` (Exposure + measure_group, which includes building the Likelihood; the
   PSFConvolver for each stamp size is built once beforehand and its build time is reported
   separately, and added in the "incl. PSF" column).
   Stamp rule: S = the smallest of 64, 96, 128, 192, 256 px with S >= 18 r_e / 0.1" for the
   galaxy's true (lensed) semi-major r_e (2 x 2 x 4.5 r_e, the paper's rule and the published
   code's model-size rule), and never below 64 px (the PSF's extent): 64 px for r_e <= 0.355".
3. **Published**: ``benchmarks/published_measure.py`` in ``benchmarks/.venv-published``, on the
   same 384 px images (TAN WCS, cd = 0.1 diag(-1, 1) / 3600, known rms and zero dc), default
   MCMC and ``mode='fast'``, working arrays allocated once (not timed per object).
4. **Report**: seconds per object (mean, median) and published/ours ratios; likelihood calls per
   object (ours: ``likelihood_calls``; published: ``likl_calls_optim + likl_calls_mcmc``) and the
   in-situ time per call (total time / total calls); one bulge+disc likelihood call at 64 px
   (ours: a C++ loop over ``Likelihood::marginal`` with a reused workspace, built from the
   current sources, and the Python loop over ``_core.Likelihood.marginal``, which also
   allocates a workspace and crosses pybind11 on every call; published: ``log_likl`` with two
   64 px ``generate_model`` calls); shear bias m, c (unweighted least squares of the pair-mean
   ellipticity against g, per component, with standard errors from the residual scatter; the
   difference published - ours from the same fit of the pair-mean difference, in which the
   common noise cancels); rms(e - e_true) per true-SNR bin (per component); the fraction of
   "bulge-mode" fits (fitted r_e > 0.9", or > 5x the true r_e when that is < 0.16"), and of fits
   with bulge fraction > 0.5 (every true bulge fraction is <= 0.5); failures and flags.

Markdown tables go to stdout, progress and build logs to stderr, everything (per-object
results included) to ``build/bench-measure/results_*.json`` (or ``--json FILE``).

Timings on a shared machine are noisy: the load average is printed at the start and the end.
"""

import argparse
import json
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "bench-measure"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PUBLISHED_PYTHON = ROOT / "benchmarks" / ".venv-published" / "bin" / "python"
SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                 "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}
os.environ.update(SINGLE_THREAD)  # before numpy is imported
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

import numpy as np  # noqa: E402

IMAGE_SIZE = 384
PIXEL_SCALE = 0.1  # arcsec
OVERSAMPLING = 3
PSF_SIZE = OVERSAMPLING * IMAGE_SIZE  # 1152: covers every model size of the published code
SIGMA = 1.0  # noise rms per pixel (the flux units are arbitrary)
WAVELENGTH_NM, DIAMETER_M, OBSCURATION = 800.0, 1.2, 0.3
DISC_TRUNCATION, BULGE_RATIO, BULGE_TRUNCATION = 4.5, 0.15, 4.5
BULGE_B = 2 * 1.0 - 0.331  # b = 2n - 0.331 for the n = 1 bulge
SNR_RANGE = (10.0, 400.0)
SNR_BINS = (10.0, 20.0, 40.0, 80.0, 160.0, math.inf)
STAMP_SIZES = (64, 96, 128, 192, 256)
SMALL_FRACTION, SMALL_RANGE, LARGE_RANGE = 0.3, (0.11, 0.16), (0.16, 0.6)
E_SIGMA, E_LIMIT = 0.25, 0.8
WCS_CRVAL = (150.0, 2.0)
WCS_CD = (np.diag([-1.0, 1.0]) * PIXEL_SCALE / 3600.0).tolist()
JACOBIAN = ((PIXEL_SCALE, 0.0), (0.0, PIXEL_SCALE))  # u = -RA = +x, v = +Dec = +y
SIM_VERSION = 1  # bump when the simulation changes, to invalidate cached .npz files

KEYS = (("ours", "mcmc"), ("ours", "map"), ("published", "mcmc"), ("published", "fast"))


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def stamp_size(re_arcsec):
    """Our stamp side (px): smallest of STAMP_SIZES with S >= 18 r_e (and >= 64 px)."""
    need = 18.0 * re_arcsec / PIXEL_SCALE
    for s in STAMP_SIZES:
        if s >= need:
            return s
    return STAMP_SIZES[-1]


# --------------------------------------------------------------------------------------------
# 1. Simulation
# --------------------------------------------------------------------------------------------

def simulate(n, seed, gmag, path):
    """Draw the galaxy images and truth with GalSim and save them to `path` (.npz)."""
    import galsim

    rng = np.random.default_rng([seed, 0])
    noise_rng = np.random.default_rng([seed, 1])
    n_pairs = n // 2
    psf = galsim.Airy(lam=WAVELENGTH_NM, diam=DIAMETER_M, obscuration=OBSCURATION,
                      scale_unit=galsim.arcsec)
    # Even array, centre on pixel [N/2, N/2] (0-based): GalSim's true centre is (N+1)/2 in
    # 1-based coordinates, i.e. 0-based N/2 - 1/2, so offset by half a pixel.
    psf_image = psf.drawImage(nx=PSF_SIZE, ny=PSF_SIZE, scale=PIXEL_SCALE / OVERSAMPLING,
                              method="no_pixel", offset=(0.5, 0.5)).array.astype(np.float64)
    if np.unravel_index(psf_image.argmax(), psf_image.shape) != (PSF_SIZE // 2, PSF_SIZE // 2):
        raise RuntimeError("PSF peak not at [N/2, N/2]")
    psf_image /= psf_image.sum()

    keys = ("x", "y", "e1_int", "e2_int", "e1_true", "e2_true", "g1", "g2", "re_int",
            "re_true", "bulge_fraction", "flux", "snr_true", "pair")
    truth = {k: np.empty(2 * n_pairs) for k in keys}
    images = np.empty((2 * n_pairs, IMAGE_SIZE, IMAGE_SIZE), dtype=np.float32)
    centre = IMAGE_SIZE // 2
    t0 = time.perf_counter()
    for k in range(n_pairs):
        if rng.random() < SMALL_FRACTION:
            re = rng.uniform(*SMALL_RANGE)
        else:
            re = math.exp(rng.uniform(math.log(LARGE_RANGE[0]), math.log(LARGE_RANGE[1])))
        bt = rng.uniform(0.0, 0.5)
        snr = math.exp(rng.uniform(math.log(SNR_RANGE[0]), math.log(SNR_RANGE[1])))
        while True:
            e_int = complex(*rng.normal(0.0, E_SIGMA, 2))
            if abs(e_int) < E_LIMIT:
                break
        g = gmag * np.exp(2j * rng.uniform(0.0, math.pi))
        for member, e_s in enumerate((e_int, -e_int)):  # -e: the galaxy rotated by 90 deg
            i = 2 * k + member
            dx, dy = rng.uniform(-0.5, 0.5, 2)
            x, y = centre + dx, centre + dy
            rh = BULGE_RATIO * re
            disc = galsim.Sersic(n=1, scale_radius=re, trunc=DISC_TRUNCATION * re)
            bulge = galsim.Sersic(n=1, scale_radius=rh / BULGE_B, trunc=BULGE_TRUNCATION * rh)
            gal = galsim.Add([(1.0 - bt) * disc, bt * bulge])
            a = abs(e_s)
            gal = gal.shear(g1=e_s.real, g2=e_s.imag).dilate(math.sqrt((1 - a) / (1 + a)))
            gal = gal.shear(g1=g.real, g2=g.imag)
            image = galsim.ImageF(IMAGE_SIZE, IMAGE_SIZE, scale=PIXEL_SCALE)
            # 0-based pixel x is GalSim's 1-based x + 1; the true centre is (N + 1) / 2.
            galsim.Convolve(gal, psf).drawImage(
                image, method="auto", offset=(x + 1 - 0.5 * (IMAGE_SIZE + 1),
                                              y + 1 - 0.5 * (IMAGE_SIZE + 1)))
            unit = image.array.astype(np.float64)
            flux = snr * SIGMA / math.sqrt(float(np.sum(unit ** 2)))
            images[i] = flux * unit + noise_rng.normal(0.0, SIGMA, unit.shape)
            e_true = (e_s + g) / (1 + np.conj(g) * e_s)
            b = abs(e_true)
            re_true = re * math.sqrt((1 - a) * (1 + b) / ((1 + a) * (1 - b)))
            for key, value in (("x", x), ("y", y), ("e1_int", e_s.real), ("e2_int", e_s.imag),
                               ("e1_true", e_true.real), ("e2_true", e_true.imag),
                               ("g1", g.real), ("g2", g.imag), ("re_int", re),
                               ("re_true", re_true), ("bulge_fraction", bt), ("flux", flux),
                               ("snr_true", snr), ("pair", k)):
                truth[key][i] = value
    log(f"simulated {2 * n_pairs} galaxies in {time.perf_counter() - t0:.1f} s")
    stamps = np.array([stamp_size(r) for r in truth["re_true"]], dtype=np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, images=images, psf=psf_image, psf_centre=PSF_SIZE // 2, sigma=SIGMA,
             pixel_scale=PIXEL_SCALE, oversampling=OVERSAMPLING, stamp_size=stamps,
             wcs_crval=np.array(WCS_CRVAL), wcs_crpix=np.array([centre + 1.0, centre + 1.0]),
             wcs_cd=np.array(WCS_CD), seed=seed, gmag=gmag, sim_version=SIM_VERSION,
             galsim_version=galsim.__version__, **truth)


def load_sims(n, seed, gmag, regenerate=False):
    path = BUILD / f"sims_v{SIM_VERSION}_n{n}_seed{seed}_g{gmag:g}.npz"
    if regenerate or not path.exists():
        simulate(n, seed, gmag, path)
    else:
        log(f"reusing {path}")
    return path, dict(np.load(path))


def psf_crop(sims, size):
    """The central 3S x 3S samples of the PSF array, renormalised, centre at 3S/2."""
    c, h = int(sims["psf_centre"]), OVERSAMPLING * size // 2
    crop = np.array(sims["psf"][c - h:c + h, c - h:c + h], dtype=np.float64)
    return crop / crop.sum(), (float(h), float(h))


def cut_stamp(sims, i):
    size = int(sims["stamp_size"][i])
    cx, cy = int(round(sims["x"][i])), int(round(sims["y"][i]))
    x0, y0 = cx - size // 2, cy - size // 2
    data = np.array(sims["images"][i][y0:y0 + size, x0:x0 + size], dtype=np.float64)
    return data, (float(sims["x"][i] - x0), float(sims["y"][i] - y0))


# --------------------------------------------------------------------------------------------
# 2. Ours
# --------------------------------------------------------------------------------------------

def build_convolvers(sims):
    import lensmc

    convolvers, build_s = {}, {}
    for size in sorted(set(int(s) for s in sims["stamp_size"]) | {64}):
        psf, centre = psf_crop(sims, size)
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            conv = lensmc.PSFConvolver(psf, size, oversampling=OVERSAMPLING, centre=centre)
            times.append(time.perf_counter() - t0)
        convolvers[size], build_s[size] = conv, float(np.median(times[1:]))
    return convolvers, build_s


def measure_ours(sims, bank, convolvers, map_only):
    import lensmc

    config = lensmc.MeasureConfig()
    config.map_only = bool(map_only)
    fields = ("e1", "e2", "re", "bulge_fraction", "flux", "snr", "weight", "e_var",
              "acceptance", "chi2", "flags", "likelihood_calls", "optimiser_calls")
    out = {k: [] for k in fields}
    out.update(seconds=[], cpu_seconds=[], error=[], stamp=[])
    n = len(sims["x"])
    for i in range(n):
        data, position = cut_stamp(sims, i)
        size = data.shape[0]
        weight = np.full_like(data, 1.0 / float(sims["sigma"]) ** 2)
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            exposure = lensmc.Exposure(data, weight, convolvers[size], JACOBIAN, [position])
            r = lensmc.measure_group([exposure], [i + 1], bank, config)[0]
            error = None
        except Exception as exc:  # a failure is a result
            r, error = {}, f"{type(exc).__name__}: {exc}"
        out["seconds"].append(time.perf_counter() - t0)
        out["cpu_seconds"].append(time.process_time() - c0)
        out["error"].append(error)
        out["stamp"].append(size)
        for k in fields:
            v = r.get(k, math.nan)
            out[k].append(float(v) if k not in ("flags",) else int(v) if error is None else 0)
    log(f"ours {'map' if map_only else 'mcmc'}: {n} objects in {sum(out['seconds']):.1f} s")
    return out


def time_python_marginal(sims, bank, convolvers, seconds=0.5, repeats=5):
    """Median wall and CPU µs of one _core.Likelihood.marginal call from Python at 64 px."""
    import lensmc
    from lensmc import _core

    i = _first_with_stamp(sims, 64)
    data, position = cut_stamp(sims, i)
    weight = np.full_like(data, 1.0 / float(sims["sigma"]) ** 2)
    exposure = lensmc.Exposure(data, weight, convolvers[64], JACOBIAN, [position])
    likelihood = _core.Likelihood(bank._core, [exposure._core], lensmc.MeasureConfig().prior)
    params = [_core.GalaxyParams(0.2 + 0.01 * math.sin(k), -0.1 + 0.01 * math.cos(k),
                                 0.3 * (1 + 0.02 * math.sin(1.7 * k)), 0.01 * math.sin(2.3 * k),
                                 0.01 * math.cos(2.9 * k)) for k in range(97)]
    marginal = likelihood.marginal
    n_calls = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.1:
        marginal(params[n_calls % 97])
        n_calls += 1
    n_calls = max(100, int(seconds * n_calls / (time.perf_counter() - t0)))
    per_call, per_call_cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(n_calls):
            marginal(params[k % 97])
        per_call.append((time.perf_counter() - t0) / n_calls)
        per_call_cpu.append((time.process_time() - c0) / n_calls)
    return 1e6 * float(np.median(per_call)), 1e6 * float(np.median(per_call_cpu))


def _first_with_stamp(sims, size):
    hits = np.flatnonzero(np.asarray(sims["stamp_size"]) == size)
    return int(hits[0]) if len(hits) else 0


def cpp_likelihood_timing(sims):
    """Build the library from the current sources and time Likelihood::marginal in C++."""
    jobs = str(os.cpu_count() or 2)
    lib, prefix, exe_build = BUILD / "lib", BUILD / "prefix", BUILD / "cpp"

    def run(cmd):
        log("+", " ".join(str(c) for c in cmd))
        subprocess.run([str(c) for c in cmd], cwd=ROOT, check=True, stdout=sys.stderr)

    run(["cmake", "-S", ROOT, "-B", lib, "-DCMAKE_BUILD_TYPE=Release",
         "-DLENSMC_BUILD_TESTS=OFF"])
    run(["cmake", "--build", lib, "-j", jobs])
    run(["cmake", "--install", lib, "--prefix", prefix])
    run(["cmake", "-S", ROOT / "benchmarks" / "likelihood_timing", "-B", exe_build,
         "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_PREFIX_PATH={prefix}"])
    run(["cmake", "--build", exe_build, "-j", jobs])

    # Input: the 64 px stamp of the first 64 px galaxy and its PSF crop.
    i = _first_with_stamp(sims, 64)
    data, (x, y) = cut_stamp(sims, i)
    psf, _ = psf_crop(sims, data.shape[0])
    path = BUILD / "likelihood_input.bin"
    with open(path, "wb") as fo:
        fo.write(struct.pack("<i", psf.shape[0]))
        fo.write(np.ascontiguousarray(psf, dtype="<f8").tobytes())
        fo.write(struct.pack("<i", data.shape[0]))
        fo.write(np.ascontiguousarray(data, dtype="<f8").tobytes())
        fo.write(struct.pack("<3d", float(sims["sigma"]), x, y))
        fo.write(struct.pack("<5d", 0.2, -0.1, 0.3, 0.0, 0.0))
    out = subprocess.run([str(exe_build / "likelihood_timing"), str(path)], check=True,
                         text=True, stdout=subprocess.PIPE).stdout
    return json.loads(out.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------
# 3. Published
# --------------------------------------------------------------------------------------------

def run_published(sims_path, out_path, fftw, seed):
    if not PUBLISHED_PYTHON.exists():
        log("creating the published venv (benchmarks/setup_published_venv.sh)")
        subprocess.run(["bash", str(ROOT / "benchmarks" / "setup_published_venv.sh")],
                       check=True, stdout=sys.stderr)
    env = dict(os.environ, **SINGLE_THREAD)
    env.pop("PYTHONPATH", None)
    cmd = [str(PUBLISHED_PYTHON), str(ROOT / "benchmarks" / "published_measure.py"),
           "--sims", str(sims_path), "--out", str(out_path), "--fftw", fftw,
           "--seed", str(seed)]
    log("+", " ".join(cmd))
    subprocess.run(cmd, check=True, env=env, cwd=ROOT)
    with open(out_path) as fo:
        return json.load(fo)


# --------------------------------------------------------------------------------------------
# 4. Analysis
# --------------------------------------------------------------------------------------------

OURS_FLAG_NAMES = None  # filled from lensmc.MEASUREMENT_FLAGS
PUBLISHED_FLAG_NAMES = {1: "star", 2: "unknown", 4: "blended", 8: "bad_residuals",
                        16: "undetected", 32: "insufficient_data", 64: "corrupt_data",
                        2 ** 20: "failure"}


def shear_fit(e, g, pair, ok, weight=None):
    """Least squares of pair-mean e_j against g_j: e = (1 + m_j) g_j + c_j, j = 1, 2.

    Only pairs whose two members are both measured (finite e) are used. `weight` (one per
    galaxy, optional) gives each pair the mean of its members' weights; the standard errors
    come from the (weighted) residual scatter, so only relative weights matter.
    """
    pairs = [p for p in np.unique(pair) if np.all(ok[pair == p]) and np.sum(pair == p) == 2]
    out = {"pairs": len(pairs)}
    if len(pairs) < 4:
        return out
    w = np.ones(len(pairs)) if weight is None else \
        np.array([np.mean(weight[pair == p]) for p in pairs])
    for j in (0, 1):
        y = np.array([e[j][pair == p].mean() for p in pairs])
        x = np.array([g[j][pair == p][0] for p in pairs])
        design = np.vstack([x, np.ones_like(x)]).T
        normal = design.T @ (w[:, None] * design)
        coef = np.linalg.solve(normal, design.T @ (w * y))
        resid = y - design @ coef
        s2 = float(np.sum(w * resid ** 2)) / (len(y) - 2)
        cov = s2 * np.linalg.inv(normal)
        out[f"m{j + 1}"] = float(coef[0] - 1.0)
        out[f"m{j + 1}_err"] = float(math.sqrt(cov[0, 0]))
        out[f"c{j + 1}"] = float(coef[1])
        out[f"c{j + 1}_err"] = float(math.sqrt(cov[1, 1]))
    return out


def difference_fit(e_a, e_b, g, pair, ok):
    """m, c of (e_a - e_b) against g: the bias difference, with the common noise cancelled."""
    diff = [e_a[j] - e_b[j] for j in (0, 1)]
    fit = shear_fit([d for d in diff], g, pair, ok)
    for j in (1, 2):  # shear_fit subtracted 1 from the slope; a difference has no 1
        if f"m{j}" in fit:
            fit[f"m{j}"] += 1.0
    return fit


def summarise(sims, results, extra):
    truth_e = np.array([sims["e1_true"], sims["e2_true"]])
    g = np.array([sims["g1"], sims["g2"]])
    pair = np.asarray(sims["pair"], dtype=int)
    snr = np.asarray(sims["snr_true"])
    re_true = np.asarray(sims["re_true"])
    bt_true = np.asarray(sims["bulge_fraction"])
    stats = {}
    for key, r in results.items():
        code, mode = key
        e = np.array([r["e1"], r["e2"]], dtype=float)
        ok = np.all(np.isfinite(e), axis=0)
        seconds = np.asarray(r["seconds"])
        cpu = np.asarray(r["cpu_seconds"])
        if code == "ours":
            calls = np.asarray(r["likelihood_calls"], dtype=float)
            bt = np.asarray(r["bulge_fraction"], dtype=float)
            flags = np.asarray(r["flags"], dtype=np.int64)
            names = OURS_FLAG_NAMES
        else:
            calls = (np.nan_to_num(np.asarray(r["likl_calls_optim"], dtype=float))
                     + np.nan_to_num(np.asarray(r["likl_calls_mcmc"], dtype=float)))
            bt = np.asarray(r["bulgefrac"], dtype=float)
            flags = np.nan_to_num(np.asarray(r["flag"], dtype=float)).astype(np.int64)
            names = PUBLISHED_FLAG_NAMES
        re = np.asarray(r["re"], dtype=float)
        s = {
            "n": int(len(seconds)),
            "seconds_mean": float(seconds.mean()),
            "seconds_median": float(np.median(seconds)),
            "seconds_total": float(seconds.sum()),
            "cpu_mean": float(cpu.mean()),
            "cpu_median": float(np.median(cpu)),
            "calls_mean": float(np.mean(calls)),
            "calls_median": float(np.median(calls)),
            "us_per_call_in_situ": float(1e6 * seconds.sum() / max(calls.sum(), 1)),
            "cpu_us_per_call_in_situ": float(1e6 * cpu.sum() / max(calls.sum(), 1)),
            "failures": int(np.sum(~ok | np.array([x is not None for x in r["error"]]))),
            "flagged": int(np.sum(flags != 0)),
            "flag_counts": {name: int(np.sum((flags & bit) != 0))
                            for bit, name in names.items() if np.any((flags & bit) != 0)},
        }
        if code == "ours":
            per_object_psf = np.array([extra["convolver_build_s"][int(sz)] for sz in r["stamp"]])
            s["seconds_mean_incl_psf"] = float(np.mean(seconds + per_object_psf))
            s["seconds_median_incl_psf"] = float(np.median(seconds + per_object_psf))
        # Bulge mode: a fit far too large (the n=1 bulge of 11x the size mimics the disc).
        big = (re > 0.9) | ((re_true < 0.16) & (re > 5.0 * re_true))
        s["bulge_mode_size"] = float(np.mean(big[ok])) if ok.any() else math.nan
        s["bulge_mode_size_count"] = int(np.sum(big & ok))
        s["bt_above_half"] = float(np.mean((bt > 0.5)[ok & (bt_true <= 0.5)])) if ok.any() \
            else math.nan
        s["bt_above_half_count"] = int(np.sum((bt > 0.5) & ok))
        either = big | (bt > 0.5)
        s["bulge_mode_any"] = float(np.mean(either[ok])) if ok.any() else math.nan
        s["bulge_mode_any_count"] = int(np.sum(either & ok))
        s["median_re_ratio"] = float(np.median(re[ok] / re_true[ok])) if ok.any() else math.nan
        # rms(e - e_true) per component, per true-SNR bin.
        rms = []
        for lo, hi in zip(SNR_BINS[:-1], SNR_BINS[1:]):
            sel = ok & (snr >= lo) & (snr < hi)
            d = (e[:, sel] - truth_e[:, sel]).ravel()
            rms.append({"lo": lo, "hi": hi, "n": int(sel.sum()),
                        "rms": float(np.sqrt(np.mean(d ** 2))) if sel.any() else math.nan})
        s["rms_by_snr"] = rms
        s["shear"] = shear_fit(e, g, pair, ok)
        # Inverse-variance weights from this code's own scatter in the galaxy's SNR bin.
        var = np.full(len(snr), np.nan)
        for b in rms:
            var[(snr >= b["lo"]) & (snr < b["hi"])] = b["rms"] ** 2
        s["shear_weighted"] = shear_fit(e, g, pair, ok & np.isfinite(var) & (var > 0),
                                        weight=1.0 / var)
        stats[f"{code}/{mode}"] = s
    # Ratios published / ours, and the bias difference on the same noise.
    for pub_mode, our_mode in (("mcmc", "mcmc"), ("fast", "map")):
        p, o = stats.get(f"published/{pub_mode}"), stats.get(f"ours/{our_mode}")
        if p and o:
            p["ratio_mean"] = p["seconds_mean"] / o["seconds_mean"]
            p["ratio_median"] = p["seconds_median"] / o["seconds_median"]
            p["ratio_mean_incl_psf"] = p["seconds_mean"] / o["seconds_mean_incl_psf"]
            p["cpu_ratio_mean"] = p["cpu_mean"] / o["cpu_mean"]
            p["cpu_ratio_median"] = p["cpu_median"] / o["cpu_median"]
            rp, ro = results[("published", pub_mode)], results[("ours", our_mode)]
            ep = np.array([rp["e1"], rp["e2"]], dtype=float)
            eo = np.array([ro["e1"], ro["e2"]], dtype=float)
            ok = np.all(np.isfinite(ep), axis=0) & np.all(np.isfinite(eo), axis=0)
            p["shear_minus_ours"] = difference_fit(ep, eo, g, pair, ok)
    return stats


def fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def pm(fit, name, scale=1.0, digits=3):
    if name not in fit:
        return "n/a"
    return f"{scale * fit[name]:+.{digits}f} ± {scale * fit[name + '_err']:.{digits}f}"


def markdown(stats, extra, n):
    label = {"ours/mcmc": "ours, MCMC", "ours/map": "ours, MAP (map_only)",
             "published/mcmc": "published, MCMC", "published/fast": "published, MAP (fast)"}
    keys = [k for k in label if k in stats]
    lines = [f"### Speed ({n} galaxies, one thread)", "",
             "Wall: time.perf_counter around each object; CPU: time.process_time (less "
             "sensitive to other jobs on the machine). Ours \"+PSF\": plus one PSFConvolver "
             "build for the object's stamp size (the published per-object time includes its "
             "PSF transforms). In situ: total time / total likelihood calls.", "",
             "| code, mode | wall s/object mean | median | CPU s/object mean | median |"
             " ours +PSF wall mean | published/ours wall mean, median | CPU mean, median |"
             " likelihood calls/object mean (median) | µs per call in situ, wall / CPU |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        s = stats[k]
        incl = fmt(s["seconds_mean_incl_psf"], 4) if "seconds_mean_incl_psf" in s else ""
        ratio = (f"{s['ratio_mean']:.1f}×, {s['ratio_median']:.1f}×"
                 f" (+PSF: {s['ratio_mean_incl_psf']:.1f}×)" if "ratio_mean" in s else "")
        cpu_ratio = (f"{s['cpu_ratio_mean']:.1f}×, {s['cpu_ratio_median']:.1f}×"
                     if "cpu_ratio_mean" in s else "")
        lines.append(f"| {label[k]} | {fmt(s['seconds_mean'], 4)} | {fmt(s['seconds_median'], 4)}"
                     f" | {fmt(s['cpu_mean'], 4)} | {fmt(s['cpu_median'], 4)} | {incl} | {ratio}"
                     f" | {cpu_ratio} | {s['calls_mean']:.0f} ({s['calls_median']:.0f}) |"
                     f" {s['us_per_call_in_situ']:.1f} / {s['cpu_us_per_call_in_situ']:.1f} |")
    lines += ["", "### One bulge+disc likelihood call at 64 px", "",
              "Median over repeats of calls with slightly different parameters each time.", "",
              "| what | wall | CPU |", "|---|---|---|"]
    cpp = extra.get("cpp_likelihood")
    if isinstance(cpp, dict):
        lines.append(f"| ours, C++ `Likelihood::marginal`, reused workspace |"
                     f" {cpp['marginal_us']:.2f} µs | {cpp['marginal_cpu_us']:.2f} µs |")
        lines.append(f"| ours, C++: one `LikelihoodWorkspace` / one `Likelihood` build (per object)"
                     f" | {cpp['workspace_us']:.1f} µs / {cpp['likelihood_build_us']:.1f} µs | |")
    else:
        lines.append(f"| ours, C++ | not run ({cpp}) | |")
    if "python_marginal_us" in extra:
        lines.append(f"| ours, Python loop over `_core.Likelihood.marginal` (includes the pybind11"
                     f" call, ~2 µs, and a new workspace per call) |"
                     f" {extra['python_marginal_us']:.2f} µs | {extra['python_marginal_cpu_us']:.2f} µs |")
    if "published_log_likl_ms" in extra:
        ms, cms = extra["published_log_likl_ms"], extra["published_log_likl_cpu_ms"]
        lines.append(f"| published, `log_likl` (2 × `generate_model` at 64 px, cross products,"
                     f" NNLS; Python) | {1e3 * ms:.1f} µs | {1e3 * cms:.1f} µs |")
        if isinstance(cpp, dict):
            lines.append(f"| ratio published / ours (C++) | {1e3 * ms / cpp['marginal_us']:.1f}× |"
                         f" {1e3 * cms / cpp['marginal_cpu_us']:.1f}× |")
        if "python_marginal_us" in extra:
            lines.append(f"| ratio published / ours (Python loop) |"
                         f" {1e3 * ms / extra['python_marginal_us']:.1f}× |"
                         f" {1e3 * cms / extra['python_marginal_cpu_us']:.1f}× |")
    lines.append(f"| ours, PSFConvolver build at 64 px (once per PSF; not in the per-object"
                 f" time) | {1e3 * extra['convolver_build_s'][64]:.2f} ms | |")
    if "published_alloc_s" in extra:
        lines.append(f"| published, `alloc_working_arrays` (once; not in the per-object time)"
                     f" | {extra['published_alloc_s']:.2f} s | |")

    lines += ["", "### Shear bias", "",
              "Fits of the pair-mean ε̂ (both members measured) against the pair's g, per "
              "component: unweighted least squares, and weighted by 1/rms² of the code's own "
              "ε̂ − ε_true in the galaxy's SNR bin (the table below). Standard errors from the "
              "residual scatter; c in units of 1e-3. Δm: the unweighted fit of the pair-mean "
              "difference published − ours, in which the common pixel noise cancels.", "",
              "| code, mode | pairs | m1 | m2 | c1 [1e-3] | c2 [1e-3] | m1 weighted |"
              " m2 weighted | Δm1 vs ours | Δm2 vs ours |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        s = stats[k]
        sh, sw, d = s["shear"], s["shear_weighted"], s.get("shear_minus_ours", {})
        lines.append(
            f"| {label[k]} | {sh['pairs']} | {pm(sh, 'm1')} | {pm(sh, 'm2')} |"
            f" {pm(sh, 'c1', 1e3, 1)} | {pm(sh, 'c2', 1e3, 1)} | {pm(sw, 'm1')} | {pm(sw, 'm2')} |"
            f" {pm(d, 'm1') if d else ''} | {pm(d, 'm2') if d else ''} |")

    lines += ["", "### Bulge-mode fits, failures and flags", "",
              "Bulge mode (size): fitted r_e > 0.9\", or > 5× the true r_e when that is < 0.16\"."
              " B/T > 0.5: every true bulge fraction is ≤ 0.5 (all disc-dominated). Failures: "
              "no finite ε̂ or an exception. Flags: any non-zero flag (ours: MEASUREMENT_FLAGS; "
              "BULGE_MODE_SWAPPED is information, not a failure).", "",
              "| code, mode | bulge mode (size) | B/T fit > 0.5 | either | median r_e fit/true |"
              " failures | flagged (by flag) |",
              "|---|---|---|---|---|---|---|"]
    for k in keys:
        s = stats[k]
        flags = ", ".join(f"{name} {c}" for name, c in s["flag_counts"].items()) or "-"
        lines.append(
            f"| {label[k]} | {100 * s['bulge_mode_size']:.1f}% ({s['bulge_mode_size_count']}) |"
            f" {100 * s['bt_above_half']:.1f}% ({s['bt_above_half_count']}) |"
            f" {100 * s['bulge_mode_any']:.1f}% ({s['bulge_mode_any_count']}) |"
            f" {fmt(s['median_re_ratio'])} | {s['failures']} | {s['flagged']} ({flags}) |")

    first = stats[keys[0]]["rms_by_snr"]
    heads = [f"SNR {b['lo']:g}–{b['hi']:g}".replace("–inf", "+") + f" (n={b['n']})"
             for b in first]
    lines += ["", "### rms(ε̂ − ε_true) per component, by true SNR", "",
              "| code, mode | " + " | ".join(heads) + " |",
              "|---|" + "---|" * len(heads)]
    for k in keys:
        lines.append(f"| {label[k]} | " + " | ".join(fmt(b["rms"], 4)
                                                      for b in stats[k]["rms_by_snr"]) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------

def environment():
    info = {"load_average_start": os.getloadavg(), "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0], "numpy": np.__version__}
    try:
        info["git_head"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True,
                                          capture_output=True).stdout.strip()
        info["git_dirty_files"] = len(subprocess.run(
            ["git", "status", "--short"], cwd=ROOT, text=True,
            capture_output=True).stdout.splitlines())
    except OSError:
        pass
    import lensmc
    from lensmc import _core
    info["lensmc"] = lensmc.__version__
    info["lensmc_core"] = _core.__file__
    info["lensmc_core_mtime"] = time.strftime("%Y-%m-%d %H:%M:%S",
                                              time.localtime(os.path.getmtime(_core.__file__)))
    return info


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=200, help="galaxies (even; default 200)")
    parser.add_argument("--quick", action="store_true", help="20 galaxies")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--gmag", type=float, default=0.02, help="|g| of every pair's shear")
    parser.add_argument("--regenerate", action="store_true", help="redraw the images")
    parser.add_argument("--skip-published", action="store_true")
    parser.add_argument("--skip-cpp", action="store_true",
                        help="no C++ likelihood timing (skips building the library)")
    parser.add_argument("--published-fftw", choices=("estimate", "measure"), default="estimate")
    parser.add_argument("--rebuild", action="store_true",
                        help="first reinstall ours into .venv: pip install '.[test]'")
    parser.add_argument("--json", type=Path, default=None, help="output JSON file")
    args = parser.parse_args()
    n = 20 if args.quick else args.n
    n -= n % 2
    if n < 8:
        parser.error("--n must be at least 8")

    if args.rebuild:
        subprocess.run([str(VENV_PYTHON), "-m", "pip", "install", "--quiet", ".[test]"],
                       cwd=ROOT, check=True, stdout=sys.stderr)
    import lensmc

    global OURS_FLAG_NAMES
    OURS_FLAG_NAMES = {int(v): k for k, v in lensmc.MEASUREMENT_FLAGS.items()}
    env = environment()
    log(f"load average at start: {env['load_average_start']}")
    BUILD.mkdir(parents=True, exist_ok=True)
    sims_path, sims = load_sims(n, args.seed, args.gmag, args.regenerate)

    extra = {}
    t0 = time.perf_counter()
    bank = lensmc.TemplateBank()
    extra["template_bank_s"] = time.perf_counter() - t0
    convolvers, extra["convolver_build_s"] = build_convolvers(sims)
    results = {("ours", "mcmc"): measure_ours(sims, bank, convolvers, map_only=False),
               ("ours", "map"): measure_ours(sims, bank, convolvers, map_only=True)}
    extra["python_marginal_us"], extra["python_marginal_cpu_us"] = \
        time_python_marginal(sims, bank, convolvers)

    if not args.skip_cpp:
        try:
            extra["cpp_likelihood"] = cpp_likelihood_timing(sims)
        except (subprocess.CalledProcessError, OSError, ValueError) as exc:
            log(f"C++ likelihood timing failed: {exc}")
            extra["cpp_likelihood"] = f"failed: {exc}"
    else:
        extra["cpp_likelihood"] = "--skip-cpp"

    if not args.skip_published:
        pub = run_published(sims_path, BUILD / f"published_n{n}_seed{args.seed}.json",
                            args.published_fftw, args.seed)
        for mode, r in pub["modes"].items():
            results[("published", mode)] = r
        extra["published_alloc_s"] = pub["alloc_working_arrays_seconds"]
        if "log_likl_64px_ms" in pub:
            extra["published_log_likl_ms"] = pub["log_likl_64px_ms"]
            extra["published_log_likl_cpu_ms"] = pub["log_likl_64px_cpu_ms"]
        extra["published_versions"] = pub["versions"]
        extra["published_fftw_flags"] = pub["fftw_flags"]

    stats = summarise(sims, results, extra)
    env["load_average_end"] = os.getloadavg()
    text = markdown(stats, extra, n)
    text += (f"\n\nlensmc {env['lensmc']} ({env['lensmc_core']}, built "
             f"{env['lensmc_core_mtime']}); git {env.get('git_head', '?')[:10]} with "
             f"{env.get('git_dirty_files', '?')} changed files; load average "
             f"{env['load_average_start'][0]:.2f} at start, {env['load_average_end'][0]:.2f} at"
             f" end, {env['cpu_count']} CPUs")
    print(text)
    out = args.json or BUILD / f"results_n{n}_seed{args.seed}.json"
    with open(out, "w") as fo:
        json.dump({"args": {k: str(v) for k, v in vars(args).items()}, "n": n,
                   "sims": str(sims_path), "environment": env, "extra": extra, "stats": stats,
                   "per_object": {f"{c}/{m}": r for (c, m), r in results.items()},
                   "truth": {k: np.asarray(sims[k]).tolist() for k in
                             ("e1_true", "e2_true", "g1", "g2", "re_true", "bulge_fraction",
                              "snr_true", "pair", "stamp_size")}},
                  fo, default=float)
    log(f"wrote {out}")


if __name__ == "__main__":
    main()
