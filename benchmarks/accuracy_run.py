"""Shear accuracy of the matched model: multiplicative and additive bias at high SNR.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    .venv/bin/python benchmarks/accuracy_run.py --quick          # pilot: 200 objects, ~15 s
    .venv/bin/python benchmarks/accuracy_run.py                  # full run (see --n)
    .venv/bin/python benchmarks/accuracy_run.py --map-only --n 8000

A benchmark, not a test. Target (issue "Simulation and calibration", deliverable 6):
|m| < 1e-3 and |c| < 1e-4 for isolated matched-model galaxies at SNR >= 50, with m pinned
to about +-1e-3.

Simulation (matched model: the galaxies are drawn with the model the fit uses)

* PSF: the built-in Euclid-like diffraction model (``lensmc.simulation.diffraction_psf``:
  1.2 m aperture, 30 % obscuration, 3 spiders, 650-950 nm band), oversampled x3 on a
  191 x 191 grid, sheared to isophote ellipticity (e1, e2) = (0.04, -0.02) in the pixel
  frame so that PSF leakage would show up in c.
* Galaxies: rendered with our ``GalaxyRenderer`` (same ``TemplateBank`` and
  ``PSFConvolver`` as the fit) on isolated 64 x 64 px stamps at 0.1"/px, Jacobian
  diag(0.1, 0.1) (u = x, v = y). Disc scale length r_e log-uniform in 0.15-0.6" (intrinsic
  semi-major axis, before the shear), bulge fraction uniform in 0-0.5, intrinsic e1, e2
  Gaussian with sigma 0.25 (|e| < 0.8), sub-pixel position uniform in +-0.5 px per object
  (the fit is given the true position as its nominal one).
* Shear and shape-noise cancellation: each drawn galaxy gives 8 objects. A shear
  g = --gmag (default 0.1) x exp(2i theta) with a random theta per galaxy is applied to
  4 clones whose intrinsic ellipticity phases are multiplied by 1, i, -1, -i (rotations by
  0, 45, 90, 135 degrees; they sum to exactly zero), and the opposite shear -g to another 4
  such clones: two clone sets (the `groups` of the bias fit) of one shear each. The shear pair
  makes the mean of g exactly 0, so m and c are uncorrelated, and cancels terms of even order
  in g from m. With |g| = 0.1 the fitted slope is the linear response plus O(|g|^2) terms:
  what is reported is the linear m at |g| = 0.1.
* Noise: uniform Gaussian, sigma = 1, independent for every object (seeded by
  (seed, object id)); weight map 1/sigma^2. The flux is the same for the 8 objects of a
  galaxy and set from the nominal SNR, drawn log-uniform in [50, 500]:
  SNR = flux sqrt(sum p^2) / sigma with p the unit-flux noiseless image of the first clone.
  ``--noiseless`` leaves the noise out (a diagnostic of the optimiser and sampler alone).
  ``--shared-noise`` gives the 8 objects of a galaxy one noise field (seeded by (seed,
  galaxy)): the clones then cross a selection cut together, which cancels most of the
  selection term's shape noise (the cut's bias is unaffected: the noise does not depend on g).
  ``--snr-range LO HI`` changes the nominal SNR range (e.g. 3 30 to see an SNR cut).

Measurement: ``Exposure`` + ``measure_group`` per object, default ``MeasureConfig`` (MCMC
500 burn-in + 200 kept), and again with ``map_only=True`` (MAP-only) on the same stamp;
``config.seed = --seed`` and a distinct id per object, so every object's random stream is
seeded by (seed, id). Galaxies are spread over ``--workers`` processes (default 2); the
result does not depend on the number of workers.

Analysis: ``lensmc.calibration.shear_bias(e, g, weight, groups=clone_set)`` per mode with
four weightings: none; the shear weights (``weight`` = 1/(C_e + 0.3^2), 0 when the fitted
r_e is below the 0.15" star-size cut); the same formula without the size cut (to separate
the cut's selection from the weights); and, as a statistically efficient supplement,
w = SNR^2 of the nominal (true) SNR, an inverse-noise-variance weight that depends only on
the truth and is the same within a clone set (it weights the high-SNR objects up, so it is
a different average of m if m depends on SNR). The shear-
weighted fit is also split (``bias_split``) into measurement (e - e_true on g) and selection
(e_true of the objects with weight > 0 on g) terms. The same fits in bins of nominal SNR
(``binned_shear_bias``), rms(e - e_true) per component per bin and the mean reported error
sqrt(C_e), the pull rms, flags and timings; m in bins of true r_e; a noise-bias fit
m(SNR) = m0 + A (100/SNR)^2 of the binned m; MCMC - MAP on the same stamps; jackknife errors
over blocks of whole galaxies (the +g and -g sets of a galaxy share its parameters). At the
end: the object count that would give sigma_m = 1e-3 and its projected wall time, from this
run's own errors and speed. ``--analyse a.npz b.npz`` re-analyses and merges earlier runs
(e.g. two seeds) without measuring.

Output: markdown tables on stdout, progress on stderr, the summary to
``build/bench-accuracy/accuracy_n<N>_seed<S>[_map][_noiseless].json`` (or ``--json FILE``)
and the per-object table next to it (same name, ``.npz``).
"""

import argparse
import hashlib
import json
import math
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "bench-accuracy"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                 "NUMEXPR_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1"}
os.environ.update(SINGLE_THREAD)  # before numpy is imported
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

import numpy as np  # noqa: E402

STAMP = 64
PIXEL_SCALE = 0.1  # arcsec
OVERSAMPLING = 3
PSF_GRID = 191  # oversampled pixels (odd), 63.7 native pixels
PSF_E = (0.04, -0.02)  # isophote ellipticity of the PSF, pixel frame
JACOBIAN = ((PIXEL_SCALE, 0.0), (0.0, PIXEL_SCALE))
SIGMA = 1.0
SNR_RANGE = (50.0, 500.0)
RE_RANGE = (0.15, 0.6)
BT_RANGE = (0.0, 0.5)
E_SIGMA, E_LIMIT = 0.25, 0.8
N_CLONES = 4
SIGNS = (1.0, -1.0)
PER_GALAXY = N_CLONES * len(SIGNS)
SNR_BINS = tuple(float(x) for x in np.round(np.geomspace(*SNR_RANGE, 6), 1))
RE_BINS = (0.15, 0.2, 0.3, 0.45, 0.6)  # intrinsic r_e, arcsec
JACKKNIFE_BLOCKS = 50
NOISE_BIAS_SNR = 100.0  # reference SNR of the noise-bias fit m(SNR) = m0 + A (100/SNR)^2
QUICK_N = 200
DEFAULT_N = 16000
TARGET_M, TARGET_C, TARGET_SIGMA_M = 1e-3, 1e-4, 1e-3
MODES = ("mcmc", "map")
WEIGHTINGS = ("unweighted", "shear", "shear_nocut", "snr2")
# Per-object measurement fields kept from measure_group.
FIELDS = ("e1", "e2", "e_var", "weight", "weight_kids", "re", "bulge_fraction", "snr",
          "flags", "acceptance", "likelihood_calls", "optimiser_calls")


def log(*args):
    print(*args, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Simulation and measurement of one galaxy (8 objects), in a worker process
# --------------------------------------------------------------------------------------------

_WORKER = {}


def make_psf():
    from lensmc.simulation import PSFConfig, diffraction_psf

    config = PSFConfig()
    config.size = PSF_GRID
    config.oversampling = OVERSAMPLING
    return diffraction_psf(config, PSF_E[0], PSF_E[1], PIXEL_SCALE)


def init_worker(psf_image, seed, gmag, modes, noiseless, shared_noise=False,
                snr_range=SNR_RANGE):
    import lensmc

    bank = lensmc.TemplateBank()
    convolver = lensmc.PSFConvolver(psf_image, STAMP, oversampling=OVERSAMPLING)
    configs = {}
    for mode in modes:
        config = lensmc.MeasureConfig()
        config.seed = seed
        config.map_only = mode == "map"
        configs[mode] = config
    _WORKER.update(lensmc=lensmc, bank=bank, convolver=convolver, configs=configs, seed=seed,
                   gmag=gmag, noiseless=noiseless, shared_noise=shared_noise,
                   snr_range=tuple(snr_range),
                   renderer=lensmc.GalaxyRenderer(bank, convolver, jacobian=JACOBIAN))


def draw_galaxy(seed, k, gmag, snr_range=SNR_RANGE):
    """The parameters shared by the 8 objects of galaxy k (a pure function of seed, k)."""
    rng = np.random.default_rng([seed, 0, k])
    re = math.exp(rng.uniform(math.log(RE_RANGE[0]), math.log(RE_RANGE[1])))
    bt = rng.uniform(*BT_RANGE)
    snr = math.exp(rng.uniform(math.log(snr_range[0]), math.log(snr_range[1])))
    while True:
        e_int = complex(*rng.normal(0.0, E_SIGMA, 2))
        if abs(e_int) < E_LIMIT:
            break
    g = gmag * np.exp(2j * rng.uniform(0.0, math.pi))
    return re, bt, snr, e_int, complex(g)


def measure_galaxy(k):
    """Render and measure the 8 objects of galaxy k; a list of one dict per object."""
    from lensmc.simulation import rotate_ellipticity, shear_ellipticity, sheared_size

    w = _WORKER
    lensmc, renderer, bank = w["lensmc"], w["renderer"], w["bank"]
    seed = w["seed"]
    re, bt, snr, e_int, g0 = draw_galaxy(seed, k, w["gmag"], w["snr_range"])
    rows, flux = [], None
    shared = np.random.default_rng([seed, 2, k]).normal(0.0, SIGMA, (STAMP, STAMP))
    for s, sign in enumerate(SIGNS):
        g = sign * g0
        for c in range(N_CLONES):
            local = s * N_CLONES + c
            oid = PER_GALAXY * k + local
            rng = np.random.default_rng([seed, 1, oid])
            dx, dy = rng.uniform(-0.5, 0.5, 2)
            e_c = complex(rotate_ellipticity(e_int, c, N_CLONES))
            e_true = complex(shear_ellipticity(e_c, g))
            re_true = float(sheared_size(re, e_c, e_true))
            disc, bulge = renderer.render(e1=e_true.real, e2=e_true.imag, re=re_true,
                                          du=dx * PIXEL_SCALE, dv=dy * PIXEL_SCALE)
            unit = (1.0 - bt) * disc + bt * bulge
            norm = math.sqrt(float(np.sum(unit ** 2)))
            if flux is None:  # the first clone fixes the galaxy's flux
                flux = snr * SIGMA / norm
            data = flux * unit
            if not w["noiseless"]:
                data = data + (shared if w["shared_noise"] else
                               rng.normal(0.0, SIGMA, data.shape))
            weight = np.full_like(data, 1.0 / SIGMA ** 2)
            position = (STAMP // 2 + dx, STAMP // 2 + dy)
            row = {"galaxy": k, "clone_set": 2 * k + s, "clone": c, "sign": sign, "id": oid,
                   "g1": g.real, "g2": g.imag, "e1_int": e_c.real, "e2_int": e_c.imag,
                   "e1_true": e_true.real, "e2_true": e_true.imag, "re_int": re,
                   "re_true": re_true, "bt_true": bt, "snr_nominal": snr,
                   "snr_true": flux * norm / SIGMA, "flux_true": flux, "dx": dx, "dy": dy}
            for mode, config in w["configs"].items():
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    exposure = lensmc.Exposure(data, weight, w["convolver"], JACOBIAN, [position])
                    r = lensmc.measure_group([exposure], [oid], bank, config)[0]
                    error = ""
                except Exception as exc:  # a failure is a result
                    r, error = {}, f"{type(exc).__name__}: {exc}"
                row[f"{mode}_seconds"] = time.perf_counter() - t0
                row[f"{mode}_cpu"] = time.process_time() - c0
                row[f"{mode}_error"] = error
                for f in FIELDS:
                    v = r.get(f, math.nan)
                    row[f"{mode}_{f}"] = (int(v) if error == "" else 0) if f == "flags" else \
                        float(v)
                m = r.get("map", [math.nan] * 7)
                row[f"{mode}_map_e1"], row[f"{mode}_map_e2"] = float(m[0]), float(m[1])
            rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------------------------

def run(n_galaxies, psf_image, seed, gmag, modes, noiseless, workers, shared_noise=False,
        snr_range=SNR_RANGE):
    args = (psf_image, seed, gmag, modes, noiseless, shared_noise, snr_range)
    rows = []
    t0 = time.perf_counter()
    every = max(1, n_galaxies // 40)
    if workers <= 1:
        init_worker(*args)
        results = map(measure_galaxy, range(n_galaxies))
        pool = None
    else:
        ctx = multiprocessing.get_context("spawn")
        pool = ctx.Pool(workers, initializer=init_worker, initargs=args)
        results = pool.imap(measure_galaxy, range(n_galaxies), chunksize=2)
    try:
        for k, galaxy_rows in enumerate(results, 1):
            rows.extend(galaxy_rows)
            if k % every == 0 or k == n_galaxies:
                elapsed = time.perf_counter() - t0
                eta = elapsed / k * (n_galaxies - k)
                log(f"  {k}/{n_galaxies} galaxies ({len(rows)} objects), {elapsed:.0f} s, "
                    f"ETA {eta:.0f} s, load {os.getloadavg()[0]:.2f}")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return rows, time.perf_counter() - t0


def columns(rows):
    """Per-object rows -> dict of numpy arrays."""
    out = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        out[key] = np.array(values)
    return out


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------

def bias_dict(b):
    return {k: float(getattr(b, k)) for k in
            ("m1", "m1_err", "m2", "m2_err", "c1", "c1_err", "c2", "c2_err",
             "m", "m_err", "c", "c_err")} | {"n_objects": int(b.n_objects),
                                              "n_points": int(b.n_points)}


def analyse(t, mode, psf_e):
    from lensmc import MEASUREMENT_FLAGS, MeasureConfig
    from lensmc.calibration import bias_split, binned_shear_bias, shear_bias

    e = np.stack([t[f"{mode}_e1"], t[f"{mode}_e2"]], axis=1)
    e_true = np.stack([t["e1_true"], t["e2_true"]], axis=1)
    g = np.stack([t["g1"], t["g2"]], axis=1)
    groups = t["clone_set"]
    snr = t["snr_nominal"]
    failed = np.array([x != "" for x in t[f"{mode}_error"]])
    ok = np.all(np.isfinite(e), axis=1) & ~failed
    shear_w = np.where(ok, np.nan_to_num(t[f"{mode}_weight"]), 0.0)
    evar = t[f"{mode}_e_var"]
    shape_noise = MeasureConfig().shape_noise  # the shear weight's formula without the cut
    nocut = np.where(ok & np.isfinite(evar), 1.0 / (np.nan_to_num(evar) + shape_noise ** 2),
                     0.0)
    weights = {"unweighted": ok.astype(float), "shear": shear_w, "shear_nocut": nocut,
               "snr2": np.where(ok, snr ** 2 / np.mean(snr ** 2), 0.0)}
    e_fill = np.where(ok[:, None], e, 0.0)  # zero-weight rows are ignored by the fits

    s = {"n_objects": int(len(e)), "failures": int(np.sum(~ok)),
         "zero_shear_weight": int(np.sum(ok & (shear_w <= 0))), "bias": {}, "binned": {}}
    flags = t[f"{mode}_flags"].astype(np.int64)
    s["flag_counts"] = {name: int(np.sum((flags & bit) != 0))
                        for name, bit in MEASUREMENT_FLAGS.items() if np.any((flags & bit) != 0)}
    galaxy = t["galaxy"]
    for name, w in weights.items():
        b = bias_dict(shear_bias(e_fill, g, w, groups=groups))
        b["alpha1"], b["alpha2"] = b["c1"] / psf_e[0], b["c2"] / psf_e[1]
        b["m_err_jackknife"], b["c_err_jackknife"] = jackknife(e_fill, g, w, groups, galaxy)
        s["bias"][name] = b
        table = binned_shear_bias(e_fill, g, w, snr, bins=SNR_BINS, groups=groups)
        s["binned"][name] = [{k: (float(row[k]) if np.isfinite(row[k]) else None)
                              for k in table.colnames} for row in table]
    table = binned_shear_bias(e_fill, g, weights["unweighted"], t["re_int"], bins=RE_BINS,
                              groups=groups)
    s["binned_re"] = [{k: (float(row[k]) if np.isfinite(row[k]) else None)
                       for k in table.colnames} for row in table]
    s["noise_bias_fit"] = noise_bias_fit(s["binned"]["unweighted"])
    split = bias_split(e_fill, e_true, g, weights["shear"], groups=groups)
    s["split_shear"] = {"measurement": bias_dict(split.measurement),
                        "selection": bias_dict(split.selection)}
    split = bias_split(e_fill, e_true, g, weights["unweighted"], groups=groups)
    s["split_unweighted"] = {"measurement": bias_dict(split.measurement)}

    # rms(e - e_true) per component, mean reported error, zero weights: per nominal-SNR bin.
    s["rms_by_snr"] = []
    edges = np.asarray(SNR_BINS)
    index = np.clip(np.searchsorted(edges, snr, side="right") - 1, 0, len(edges) - 2)
    for k in range(len(edges) - 1):
        sel = ok & (index == k)
        d = (e[sel] - e_true[sel])
        finite_var = sel & np.isfinite(evar) & (evar > 0)
        s["rms_by_snr"].append({
            "lo": float(edges[k]), "hi": float(edges[k + 1]), "n": int(sel.sum()),
            "rms": float(np.sqrt(np.mean(d ** 2))) if sel.any() else math.nan,
            "rms1": float(np.sqrt(np.mean(d[:, 0] ** 2))) if sel.any() else math.nan,
            "rms2": float(np.sqrt(np.mean(d[:, 1] ** 2))) if sel.any() else math.nan,
            "mean_d1": float(np.mean(d[:, 0])) if sel.any() else math.nan,
            "mean_d2": float(np.mean(d[:, 1])) if sel.any() else math.nan,
            "sigma_reported": float(np.sqrt(np.mean(evar[finite_var])))
            if finite_var.any() else math.nan,
            "zero_weight": int(np.sum(sel & (shear_w <= 0))),
        })
    d = e[ok] - e_true[ok]
    s["rms_all"] = float(np.sqrt(np.mean(d ** 2)))
    sig = np.sqrt(evar)
    pull_ok = ok & np.isfinite(sig) & (sig > 0)
    pulls = (e - e_true)[pull_ok] / sig[pull_ok, None]
    s["pull_rms"] = float(np.sqrt(np.mean(pulls ** 2)))
    for b in s["rms_by_snr"]:
        sel = pull_ok[pull_ok] & (snr[pull_ok] >= b["lo"]) & (snr[pull_ok] < b["hi"])
        b["pull_rms"] = float(np.sqrt(np.mean(pulls[sel] ** 2))) if sel.any() else math.nan
    seconds = t[f"{mode}_seconds"]
    cpu = t[f"{mode}_cpu"]
    s["seconds_mean"] = float(np.mean(seconds))
    s["cpu_mean"] = float(np.mean(cpu))
    s["cpu_total"] = float(np.sum(cpu))
    s["calls_mean"] = float(np.nanmean(t[f"{mode}_likelihood_calls"]))
    if mode == "mcmc":
        s["acceptance_median"] = float(np.nanmedian(t["mcmc_acceptance"]))
    return s


def jackknife(e, g, w, groups, galaxy, blocks=JACKKNIFE_BLOCKS):
    """Delete-one-block jackknife errors of m and c over blocks of whole galaxies: the +g and
    -g clone sets of a galaxy share its parameters, which shear_bias treats as independent."""
    from lensmc.calibration import shear_bias

    label = galaxy % blocks
    if len(np.unique(label)) < blocks:
        return math.nan, math.nan
    m, c = [], []
    for k in range(blocks):
        keep = label != k
        b = shear_bias(e[keep], g[keep], w[keep], groups=groups[keep])
        m.append(b.m)
        c.append(b.c)
    m, c = np.array(m), np.array(c)
    scale = (blocks - 1) / blocks
    return (float(np.sqrt(scale * np.sum((m - m.mean()) ** 2))),
            float(np.sqrt(scale * np.sum((c - c.mean()) ** 2))))


def noise_bias_fit(rows):
    """Weighted least squares of the binned m against x = (100 / <SNR>)^2 with the bins' own
    errors (no chi^2 rescaling): m = m0 + A x, A the noise-bias amplitude at SNR 100."""
    rows = [r for r in rows if r["m"] is not None and r["m_err"] and r["x_mean"]]
    if len(rows) < 3:
        return None
    x = np.array([(NOISE_BIAS_SNR / r["x_mean"]) ** 2 for r in rows])
    y = np.array([r["m"] for r in rows])
    w = 1.0 / np.array([r["m_err"] for r in rows]) ** 2
    design = np.stack([np.ones_like(x), x], axis=1)
    cov = np.linalg.inv(design.T @ (w[:, None] * design))
    m0, a = cov @ design.T @ (w * y)
    chi2 = float(np.sum(w * (y - m0 - a * x) ** 2))
    return {"m0": float(m0), "m0_err": float(math.sqrt(cov[0, 0])), "A": float(a),
            "A_err": float(math.sqrt(cov[1, 1])), "chi2": chi2, "dof": len(rows) - 2,
            "m_at_50": float(m0 + a * (NOISE_BIAS_SNR / 50.0) ** 2)}


def difference_fit(t):
    """m, c of e_MCMC - e_MAP on g (same data, so the pixel noise largely cancels)."""
    from lensmc.calibration import shear_bias

    e = np.stack([t["mcmc_e1"] - t["map_e1"], t["mcmc_e2"] - t["map_e2"]], axis=1)
    g = np.stack([t["g1"], t["g2"]], axis=1)
    ok = np.all(np.isfinite(e), axis=1)
    b = bias_dict(shear_bias(np.where(ok[:, None], e, 0.0) + g, g, ok.astype(float),
                             groups=t["clone_set"]))
    return b


def projection(stats, n_objects, wall, workers):
    """Objects needed for sigma_m = TARGET_SIGMA_M (unweighted fit of the first mode, errors
    scaling as 1/sqrt(N)), and the wall time at this run's throughput."""
    out = {}
    throughput = n_objects / wall  # objects per second, all modes included
    for mode, s in stats.items():
        m_err = s["bias"]["unweighted"]["m_err"]
        need = int(math.ceil(n_objects * (m_err / TARGET_SIGMA_M) ** 2))
        out[mode] = {"m_err": m_err, "n_for_sigma_m": need,
                     "c_err_at_that_n": s["bias"]["unweighted"]["c_err"]
                     * math.sqrt(n_objects / max(need, 1))}
    out["throughput_objects_per_s"] = throughput
    out["cpu_per_object_all_modes"] = float(sum(s["cpu_mean"] for s in stats.values()))
    out["workers"] = workers
    return out


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------

def pm(b, name, scale, digits=2):
    v, e = b.get(name), b.get(name + "_err")
    if v is None or e is None or not (math.isfinite(v) and math.isfinite(e)):
        return "n/a"
    return f"{scale * v:+.{digits}f} ± {scale * e:.{digits}f}"


def verdict(b):
    """For m and c (component averages): "met" if |x| + 2 sigma < target, "missed" if
    |x| - 2 sigma > target, "open" otherwise (the run cannot tell)."""
    def one(x, err, target):
        if abs(x) + 2 * err < target:
            return "met"
        return "missed" if abs(x) - 2 * err > target else "open"
    return f"{one(b['m'], b['m_err'], TARGET_M)} / {one(b['c'], b['c_err'], TARGET_C)}"


def markdown(summary):
    stats = summary["stats"]
    label = {"mcmc": "MCMC (500 + 200)", "map": "MAP only"}
    wlabel = {"unweighted": "unweighted", "shear": "shear weight",
              "shear_nocut": "shear weight, no size cut", "snr2": "SNR² (truth)"}
    n = summary["n_objects"]
    lines = [f"### Shear bias, matched model ({n} objects = {n // PER_GALAXY} galaxies × 4 "
             f"rotations × ±g, |g| = {summary['gmag']:g}{', NOISELESS' if summary['noiseless'] else ''})",
             "",
             "ε̂ = (1 + m) g + c per component, `shear_bias(..., groups=clone_set)` "
             f"({n // N_CLONES} clone sets); m in units of 1e-3, c in units of 1e-4. "
             "m, c: component averages. Targets |m| < 1e-3 and |c| < 1e-4: met if |x| + 2σ is "
             "below the target, missed if |x| − 2σ is above it, open otherwise.", "",
             "| mode | weights | m1 [1e-3] | m2 [1e-3] | m [1e-3] | c1 [1e-4] | c2 [1e-4] |"
             " c [1e-4] | target m / c |",
             "|---|---|---|---|---|---|---|---|---|"]
    for mode, s in stats.items():
        for wname in WEIGHTINGS:
            b = s["bias"][wname]
            lines.append(f"| {label[mode]} | {wlabel[wname]} | {pm(b, 'm1', 1e3)} |"
                         f" {pm(b, 'm2', 1e3)} | {pm(b, 'm', 1e3)} | {pm(b, 'c1', 1e4)} |"
                         f" {pm(b, 'c2', 1e4)} | {pm(b, 'c', 1e4)} | {verdict(b)} |")
    lines += ["", f"Jackknife errors ({JACKKNIFE_BLOCKS} blocks of whole galaxies, so that the ±g "
              "sets of a galaxy stay together): " + "; ".join(
                  f"{label[mode]} {wlabel[w]} σ_m {1e3 * s['bias'][w]['m_err_jackknife']:.2f}"
                  f"e-3, σ_c {1e4 * s['bias'][w]['c_err_jackknife']:.2f}e-4"
                  for mode, s in stats.items() for w in ("unweighted", "snr2"))]
    psf = summary["psf"]
    lines += ["", f"PSF adaptive-moment ellipticity ({psf['e1']:+.4f}, {psf['e2']:+.4f}); "
              "c_i / e_PSF,i (an upper bound on the leakage α_i, one PSF only): " + "; ".join(
                  f"{label[mode]} α1 {s['bias']['unweighted']['alpha1']:+.4f}, "
                  f"α2 {s['bias']['unweighted']['alpha2']:+.4f}" for mode, s in stats.items()),
              "", "Shear-weighted fit split into measurement (ε̂ − ε_true on g) and selection "
              "(ε_true of the weight > 0 objects on g) terms; unweighted measurement term:", "",
              "| mode | term | m1 [1e-3] | m2 [1e-3] | c1 [1e-4] | c2 [1e-4] |",
              "|---|---|---|---|---|---|"]
    for mode, s in stats.items():
        for term, b in (("measurement, shear weight", s["split_shear"]["measurement"]),
                        ("selection, shear weight", s["split_shear"]["selection"]),
                        ("measurement, unweighted", s["split_unweighted"]["measurement"])):
            lines.append(f"| {label[mode]} | {term} | {pm(b, 'm1', 1e3)} | {pm(b, 'm2', 1e3)} |"
                         f" {pm(b, 'c1', 1e4)} | {pm(b, 'c2', 1e4)} |")

    heads = [f"{b['lo']:g}–{b['hi']:g}" for b in next(iter(stats.values()))["rms_by_snr"]]
    for wname in ("unweighted", "shear", "shear_nocut"):
        lines += ["", f"### m and c by nominal SNR ({wlabel[wname]}); m [1e-3], c [1e-4]", "",
                  "| mode | quantity | " + " | ".join(f"SNR {h}" for h in heads) + " |",
                  "|---|---|" + "---|" * len(heads)]
        for mode, s in stats.items():
            rows = s["binned"][wname]
            for q, scale in (("m", 1e3), ("c1", 1e4), ("c2", 1e4)):
                cells = [pm(r, q, scale, 1) if r[q] is not None else "n/a" for r in rows]
                lines.append(f"| {label[mode]} | {q} | " + " | ".join(cells) + " |")
    lines += ["", "Noise-bias fit of the unweighted binned m: m(SNR) = m0 + A (100/SNR)², "
              "bins' own errors:", ""]
    for mode, s in stats.items():
        f = s["noise_bias_fit"]
        if f:
            lines.append(f"- {label[mode]}: m0 = {1e3 * f['m0']:+.2f} ± {1e3 * f['m0_err']:.2f}, "
                         f"A = {1e3 * f['A']:+.2f} ± {1e3 * f['A_err']:.2f} (×1e-3; m at SNR 50 "
                         f"{1e3 * f['m_at_50']:+.1f}e-3), χ² = {f['chi2']:.1f} for {f['dof']} dof")
    heads_re = [f"{r['x_low']:g}–{r['x_high']:g}″" for r in next(iter(stats.values()))["binned_re"]]
    lines += ["", "### m and c by intrinsic r_e (unweighted); m [1e-3], c [1e-4]", "",
              "| mode | quantity | " + " | ".join(f"r_e {h}" for h in heads_re) + " |",
              "|---|---|" + "---|" * len(heads_re)]
    for mode, s in stats.items():
        rows = s["binned_re"]
        lines.append(f"| {label[mode]} | n | " + " | ".join(str(int(r["n_objects"]))
                                                           for r in rows) + " |")
        for q, scale in (("m", 1e3), ("c1", 1e4), ("c2", 1e4)):
            cells = [pm(r, q, scale, 1) if r[q] is not None else "n/a" for r in rows]
            lines.append(f"| {label[mode]} | {q} | " + " | ".join(cells) + " |")
    if "mcmc_minus_map" in summary:
        b = summary["mcmc_minus_map"]
        lines += ["", f"MCMC − MAP on the same stamps (ε̂_MCMC − ε̂_MAP + g on g, unweighted): "
                  f"Δm = {pm(b, 'm', 1e3)} ×1e-3, Δc = {pm(b, 'c', 1e4)} ×1e-4."]
    lines += ["", "### rms(ε̂ − ε_true) per component by nominal SNR", "",
              "rms over both components; σ_rep = sqrt(mean C_ε), the code's reported error; "
              "pull: rms of (ε̂ − ε_true)/√C_ε; mean ε̂ − ε_true per component in 1e-4; w=0: "
              "objects with zero shear weight.", "",
              "| mode | quantity | " + " | ".join(f"SNR {h}" for h in heads) + " | all |",
              "|---|---|" + "---|" * (len(heads) + 1)]
    for mode, s in stats.items():
        r = s["rms_by_snr"]
        lines.append(f"| {label[mode]} | n | " + " | ".join(str(b["n"]) for b in r)
                     + f" | {s['n_objects'] - s['failures']} |")
        lines.append(f"| {label[mode]} | rms | " + " | ".join(f"{b['rms']:.4f}" for b in r)
                     + f" | {s['rms_all']:.4f} |")
        lines.append(f"| {label[mode]} | σ_rep | " + " | ".join(
            f"{b['sigma_reported']:.4f}" for b in r) + " | |")
        lines.append(f"| {label[mode]} | pull | " + " | ".join(
            f"{b['pull_rms']:.3f}" for b in r) + f" | {s['pull_rms']:.3f} |")
        lines.append(f"| {label[mode]} | mean Δe1, Δe2 [1e-4] | " + " | ".join(
            f"{1e4 * b['mean_d1']:+.1f}, {1e4 * b['mean_d2']:+.1f}" for b in r) + " | |")
        lines.append(f"| {label[mode]} | w=0 | " + " | ".join(str(b["zero_weight"]) for b in r)
                     + f" | {s['zero_shear_weight']} |")

    lines += ["", "### Failures, flags, time", "",
              "CPU and wall seconds per object and measurement mode, inside the worker "
              "(wall is inflated when the machine is shared).", "",
              "| mode | failures | zero shear weight | flags | CPU s/object | wall s/object"
              " (per process) | likelihood calls/object | median acceptance |",
              "|---|---|---|---|---|---|---|---|"]
    for mode, s in stats.items():
        flags = ", ".join(f"{k} {v}" for k, v in s["flag_counts"].items()) or "-"
        acc = f"{s['acceptance_median']:.2f}" if "acceptance_median" in s else ""
        lines.append(f"| {label[mode]} | {s['failures']} | {s['zero_shear_weight']} | {flags} |"
                     f" {s['cpu_mean']:.4f} | {s['seconds_mean']:.4f} | {s['calls_mean']:.0f} |"
                     f" {acc} |")
    p = summary["projection"]
    env = summary["environment"]
    runs = env.get("runs") or [{"seed": summary["seed"], "wall_seconds": summary["wall_seconds"],
                                "environment": env}]
    lines.append("")
    for r in runs:
        e = r.get("environment") or {}
        load = (f"load average {e['load_average_start'][0]:.2f} at start, "
                f"{e['load_average_end'][0]:.2f} at end, " if "load_average_end" in e else "")
        lines.append(("" if len(runs) == 1 else "- ")
                     + f"Seed {r['seed']}: wall time {r.get('wall_seconds') or math.nan:.0f} s on "
                     f"{summary['workers']} workers; {load}{e.get('cpu_count', '?')} CPUs; lensmc "
                     f"{e.get('lensmc', '?')}, _core md5 {e.get('lensmc_core_md5', '?')[:8]} "
                     f"(built {e.get('lensmc_core_mtime', '?')}), git "
                     f"{e.get('git_head', '?')[:10]} with {e.get('git_dirty_files', '?')} "
                     "changed files.")
    lines.append("")
    for mode in stats:
        q = p[mode]
        lines.append(f"Projection ({label[mode]}, unweighted): σ_m = {q['m_err']:.2e} here; "
                     f"σ_m = 1e-3 needs ~{q['n_for_sigma_m']} objects "
                     f"(~{q['n_for_sigma_m'] / p['throughput_objects_per_s'] / 60:.0f} min at "
                     f"{p['throughput_objects_per_s']:.1f} objects/s, all modes), where σ_c ≈ "
                     f"{q['c_err_at_that_n']:.1e}.")
    return "\n".join(lines)


def environment():
    import lensmc
    from lensmc import _core

    info = {"load_average_start": os.getloadavg(), "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0], "numpy": np.__version__,
            "lensmc": lensmc.__version__, "lensmc_core": _core.__file__,
            "lensmc_core_mtime": time.strftime("%Y-%m-%d %H:%M:%S",
                                               time.localtime(os.path.getmtime(_core.__file__)))}
    with open(_core.__file__, "rb") as fo:
        info["lensmc_core_md5"] = hashlib.md5(fo.read()).hexdigest()
    try:
        info["git_head"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, text=True,
                                          capture_output=True).stdout.strip()
        info["git_dirty_files"] = len(subprocess.run(
            ["git", "status", "--short"], cwd=ROOT, text=True,
            capture_output=True).stdout.splitlines())
    except OSError:
        pass
    return info


def load_tables(paths):
    """Per-object tables of earlier runs, merged (galaxy and clone-set labels made unique),
    and the summaries (.json next to each .npz) when present."""
    tables, metas, offset = [], [], 0
    for path in paths:
        with np.load(path) as f:
            t = {k: f[k] for k in f.files}
        t["galaxy"] = t["galaxy"] + offset
        t["clone_set"] = 2 * t["galaxy"] + (t["clone_set"] % 2)
        offset = int(t["galaxy"].max()) + 1
        tables.append(t)
        meta = Path(path).with_suffix(".json")
        metas.append(json.load(open(meta)) if meta.exists() else {})
    keys = set.intersection(*(set(t) for t in tables))
    return {k: np.concatenate([t[k] for t in tables]) for k in sorted(keys)}, metas


def main():
    global SNR_BINS
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=DEFAULT_N,
                        help=f"objects (rounded up to a multiple of {PER_GALAXY}; "
                             f"default {DEFAULT_N})")
    parser.add_argument("--quick", action="store_true", help=f"pilot: {QUICK_N} objects")
    parser.add_argument("--map-only", action="store_true",
                        help="measure with map_only=True only (no MCMC run)")
    parser.add_argument("--seed", type=int, default=1, help="simulation and measurement seed")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--gmag", type=float, default=0.1, help="|g| of every shear (0.1)")
    parser.add_argument("--shared-noise", action="store_true",
                        help="one noise field for the 8 objects of a galaxy")
    parser.add_argument("--snr-range", type=float, nargs=2, default=SNR_RANGE,
                        metavar=("LO", "HI"), help="nominal SNR range (default 50 500)")
    parser.add_argument("--noiseless", action="store_true",
                        help="diagnostic: no pixel noise (the weights still assume sigma = 1)")
    parser.add_argument("--analyse", type=Path, nargs="+", metavar="NPZ",
                        help="measure nothing: re-analyse (and merge) the per-object tables "
                             "of earlier runs, e.g. two seeds")
    parser.add_argument("--json", type=Path, default=None, help="output JSON file")
    args = parser.parse_args()
    if tuple(args.snr_range) != SNR_RANGE:
        SNR_BINS = tuple(float(x) for x in np.round(np.geomspace(*args.snr_range, 6), 1))
    env = environment()
    t0 = time.perf_counter()
    psf = make_psf()
    log(f"PSF: {psf.image.shape}, adaptive e = ({psf.e1:+.4f}, {psf.e2:+.4f}), "
        f"{time.perf_counter() - t0:.1f} s")

    if args.analyse:
        t, metas = load_tables(args.analyse)
        modes = tuple(m for m in MODES if f"{m}_e1" in t)
        n = len(t["id"])
        seeds = [m.get("seed") for m in metas]
        gmag = float(np.unique(np.round(np.hypot(t["g1"], t["g2"]), 12))[0])
        noiseless = any(m.get("noiseless") for m in metas)
        wall = sum(m.get("wall_seconds", math.nan) for m in metas)
        workers = metas[0].get("workers", 0) if metas else 0
        env["runs"] = [{"file": str(p), "seed": m.get("seed"),
                        "wall_seconds": m.get("wall_seconds"),
                        "environment": m.get("environment")} for p, m in zip(args.analyse, metas)]
        default_out = BUILD / f"accuracy_n{n}_merged.json"
    else:
        n = QUICK_N if args.quick else args.n
        n_galaxies = max(2, math.ceil(n / PER_GALAXY))
        n = n_galaxies * PER_GALAXY
        modes = ("map",) if args.map_only else MODES
        if not 0 < args.gmag < 0.5:
            parser.error("--gmag must be in (0, 0.5)")
        gmag, noiseless, workers, seeds = args.gmag, args.noiseless, args.workers, args.seed
        log(f"accuracy run: {n} objects ({n_galaxies} galaxies x {PER_GALAXY}), modes {modes}, "
            f"{workers} workers, seed {args.seed}, |g| {gmag}; load {env['load_average_start']}")
        rows, wall = run(n_galaxies, psf.image, args.seed, gmag, modes, noiseless, workers,
                         args.shared_noise, args.snr_range)
        t = columns(rows)
        suffix = ("_map" if args.map_only else "") + ("_noiseless" if noiseless else "")
        default_out = BUILD / f"accuracy_n{n}_seed{args.seed}{suffix}.json"

    stats = {mode: analyse(t, mode, (psf.e1, psf.e2)) for mode in modes}
    env["load_average_end"] = os.getloadavg()
    summary = {"args": {k: str(v) for k, v in vars(args).items()}, "n_objects": n,
               "n_galaxies": n // PER_GALAXY, "seed": seeds, "gmag": gmag,
               "noiseless": noiseless, "modes": list(modes), "workers": workers,
               "wall_seconds": wall, "snr_bins": SNR_BINS, "re_bins": RE_BINS,
               "psf": {"e1": psf.e1, "e2": psf.e2, "model_e1": PSF_E[0], "model_e2": PSF_E[1],
                       "grid": PSF_GRID, "oversampling": OVERSAMPLING},
               "environment": env, "stats": stats,
               "projection": projection(stats, n, wall, workers)}
    if set(MODES) <= set(modes):
        summary["mcmc_minus_map"] = difference_fit(t)
    print(markdown(summary))
    out = args.json or default_out
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as fo:
        json.dump(summary, fo, indent=1, default=float)
    if not args.analyse:
        np.savez_compressed(out.with_suffix(".npz"), **t)
        log(f"wrote {out} and {out.with_suffix('.npz')}")
    else:
        log(f"wrote {out}")


if __name__ == "__main__":
    main()
