"""Model bias: ring tests on galaxies the model does not describe, with and without metacal.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    .venv/bin/python benchmarks/model_bias.py                 # default: ~12 min on 2 busy cores
    .venv/bin/python benchmarks/model_bias.py --quick         # 2 galaxies per family
    .venv/bin/python benchmarks/model_bias.py --galaxies 16 --snr inf 50 20 --metacal-noisy
    .venv/bin/python benchmarks/model_bias.py --template disc_truncation=4.5   # the paper's disc
    .venv/bin/python benchmarks/model_bias.py --grid disc_truncation=4.5,6,8 --galaxies 8

``--template NAME=VALUE ...`` sets the fits' TemplateBank (and the matched family's model);
``--grid NAME=V1,V2 ...`` fits every combination on the same noiseless stamps, MAP only, and
ranks them by the worst |m| over the families (``model_bias_grid.py``; benchmarks/README.md,
"Template defaults from model bias").

For every family below, ``--galaxies`` galaxies are drawn by GalSim (the independent
renderer), each at 4 orientations (rotated by 0, 45, 90, 135 degrees: ellipticity phases
1, i, -1, -i, so the intrinsic shapes cancel) under 4 shears (+g, 0), (-g, 0), (0, +g),
(0, -g) with g = ``--gmag`` (0.05): 16 stamps per galaxy. Stamps are 0.1"/px, 64 px (96 px
for the largest discs), the PSF is the project's Euclid-like diffraction model
(``lensmc.simulation.diffraction_psf``: 1.2 m, 30 % obscuration, 3 spiders, 650-950 nm,
ellipticity (0.03, -0.02)), x3 oversampled; the truth is drawn with that very PSF image
(so the PSF model is exact and only the galaxy model can be wrong), with the pixel.

The families other than ``matched`` are drawn from the paper's model and its variants,
whatever the fit's template settings, so that every setting meets the same galaxies.
Families (disc scale length r_e log-uniform in 0.15-0.45", intrinsic |e| uniform in
0.1-0.5 at a random angle, B/T = 0.3 where there is a bulge):

* ``matched``: the model itself (the fit's template settings, ``--template``; by default the
  bank's defaults), the control;
* ``paper``: the matched family's galaxies drawn from the paper's model (disc truncated at
  4.5 r_e, n = 1 bulge with r_h = 0.15 r_e truncated at 4.5 r_h): the same as ``matched``
  when the fit uses the paper's model, a model-bias family otherwise;
* ``untruncated``: an untruncated exponential disc alone;
* ``sersic``: truncated disc + Sersic bulge with n = 1, 2, 3, 4 in turn and r_h / r_e
  log-uniform in 0.05-0.5;
* ``misaligned``: bulge and disc with independent ellipticities and position angles;
* ``offcentre``: the model's bulge shifted by 0.05-0.15" from the disc centre;
* ``knots``: disc + 25 % of the light in 30 ``galsim.RandomKnots`` of the disc's size;
* ``small``: untruncated exponential + n = 2 bulge (B/T 0.2, r_h = 0.3 of the disc's), total
  half-light radius uniform in 0.08-0.2".

Noise: ``--snr`` levels (default ``inf 50 20``; inf is noiseless; SNR is the optimal
flux sqrt(sum p^2)/sigma). The noise is shared by the +g and -g stamps of an orientation
(and so is the fit's seed), which cancels most of its effect on m; c and m still carry
noise bias, which is what the noisy levels are for.

Measured: the default ``MeasureConfig`` (posterior mean, tempered MCMC) and
``map_only=True`` (MAP), on the stamp with the true PSF; and the metacal response
(``lensmc.metacal.metacal_group``, delta = 0.01, Gaussian reconvolution PSF chosen by the
aliasing rule, 90-degree-rotated fix-noise on noisy stamps) on the noiseless level (and the
noisy ones with ``--metacal-noisy``), with the same two configs.

Reported per family, SNR and estimator: m1, m2, c1, c2 (1e-3) from the pooled ring
(m_i = (<e_i>(+g_i) - <e_i>(-g_i)) / 2g - 1, c_i = (<e_i>(+g_i) + <e_i>(-g_i)) / 2, and for
metacal with <e> replaced by <R>^-1 <e_noshear>, <R> over all the family's stamps), with
jackknife errors over galaxies; the mean R11, R22; CPU seconds per object. Markdown on
stdout; everything to ``build/bench-model-bias/model_bias_*.json`` (``--json``); a figure
with ``--plot FILE``.
"""

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "bench-model-bias"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
os.environ.update({k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")})
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

import numpy as np  # noqa: E402

PIXEL_SCALE = 0.1
OVERSAMPLING = 3
JACOBIAN = np.diag([PIXEL_SCALE, PIXEL_SCALE])
PSF_E = (0.03, -0.02)
FAMILIES = ("matched", "untruncated", "sersic", "misaligned", "offcentre", "knots", "small",
            "paper")
ROTATIONS = 4
SHEARS = ((1, 0), (-1, 0), (0, 1), (0, -1))  # in units of gmag
#: The template settings a run can vary (``--template``, ``--grid``): TemplateBank arguments.
TEMPLATE_FIELDS = ("disc_truncation", "bulge_sersic_index", "bulge_size_ratio",
                   "bulge_truncation", "kappa_max")
#: The paper's model (DESIGN.md section 2). The families other than ``matched`` are drawn
#: from it, whatever template the fit uses, so that every candidate meets the same galaxies.
PAPER_MODEL = {"disc_truncation": 4.5, "bulge_sersic_index": 1.0, "bulge_size_ratio": 0.15,
               "bulge_truncation": 4.5}


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def make_psf():
    """The Euclid-like diffraction PSF image (x3, odd, unit sum) of every stamp."""
    from lensmc.simulation.config import PSFConfig
    from lensmc.simulation.psf_models import diffraction_psf

    return diffraction_psf(PSFConfig(), PSF_E[0], PSF_E[1], PIXEL_SCALE).image


def _model_galaxy(galsim, re, gsp, model):
    """The model's truncated disc and bulge of scale length `re` (`model`: template dict)."""
    disc = galsim.Sersic(n=1, scale_radius=re, trunc=model["disc_truncation"] * re,
                         gsparams=gsp)
    n = model["bulge_sersic_index"]
    rh = model["bulge_size_ratio"] * re
    b = 2.0 * n - 0.331  # the template bank's Sersic coefficient
    bulge = galsim.Sersic(n=n, scale_radius=rh / b**n, trunc=model["bulge_truncation"] * rh,
                          gsparams=gsp)
    return disc, bulge


def bank_settings(template):
    """The full template settings: the bank's defaults overridden by `template`."""
    import lensmc

    config = lensmc.TemplateBank().config
    settings = {name: float(getattr(config, name)) for name in TEMPLATE_FIELDS}
    settings.update({name: float(value) for name, value in (template or {}).items()})
    return settings


def _shape(profile, e):
    """Our ellipticity e = (a-b)/(a+b) with the semi-major axis kept."""
    a = abs(e)
    return profile.shear(g1=e.real, g2=e.imag).dilate(math.sqrt((1 - a) / (1 + a)))


def rng_family(family):
    """The family whose random streams `family` uses: the paper family is the matched one's
    galaxies (shapes, sizes, offsets) drawn from the paper's model."""
    return "matched" if family == "paper" else family


def draw_family(family, k, seed, matched_model=None):
    """Galaxy `k` of `family`: (GalSim profile before rotation and shear, r_e for the stamp).

    `matched_model` (template settings, default the bank's defaults) is the model the
    ``matched`` family is drawn from; the other families use :data:`PAPER_MODEL`.
    """
    import galsim

    rng = np.random.default_rng([seed, FAMILIES.index(rng_family(family)), k])
    gsp = galsim.GSParams(folding_threshold=1e-3, maxk_threshold=1e-4)
    re = math.exp(rng.uniform(math.log(0.15), math.log(0.45)))
    e = rng.uniform(0.1, 0.5) * np.exp(2j * rng.uniform(0, math.pi))
    bt = 0.3
    disc, bulge = _model_galaxy(galsim, re, gsp, PAPER_MODEL)
    if family == "paper":
        gal = _shape(galsim.Add([(1 - bt) * disc, bt * bulge]), e)
    elif family == "matched":
        m_disc, m_bulge = _model_galaxy(galsim, re, gsp, matched_model or bank_settings(None))
        gal = _shape(galsim.Add([(1 - bt) * m_disc, bt * m_bulge]), e)
    elif family == "untruncated":
        gal = _shape(galsim.Exponential(scale_radius=re, gsparams=gsp), e)
    elif family == "sersic":
        n = 1 + k % 4
        ratio = math.exp(rng.uniform(math.log(0.05), math.log(0.5)))
        sersic = galsim.Sersic(n=n, half_light_radius=ratio * re, gsparams=gsp)
        gal = _shape(galsim.Add([(1 - bt) * disc, bt * sersic]), e)
    elif family == "misaligned":
        e_b = rng.uniform(0.0, 0.4) * np.exp(2j * rng.uniform(0, math.pi))
        gal = galsim.Add([(1 - bt) * _shape(disc, e), bt * _shape(bulge, e_b)])
    elif family == "offcentre":
        shift = rng.uniform(0.05, 0.15) * np.exp(1j * rng.uniform(0, 2 * math.pi))
        gal = galsim.Add([(1 - bt) * _shape(disc, e),
                          bt * _shape(bulge, e).shift(shift.real, shift.imag)])
    elif family == "knots":
        hlr = galsim.Exponential(scale_radius=re).half_light_radius
        knots = galsim.RandomKnots(30, half_light_radius=hlr, flux=0.25,
                                   rng=galsim.BaseDeviate(int(rng.integers(1, 2**31))),
                                   gsparams=gsp)
        gal = galsim.Add([_shape(galsim.Exponential(scale_radius=re, flux=0.75, gsparams=gsp),
                                 e), knots])
    elif family == "small":
        hlr = rng.uniform(0.08, 0.2)
        d = galsim.Exponential(half_light_radius=hlr, flux=0.8, gsparams=gsp)
        b = galsim.Sersic(n=2, half_light_radius=0.3 * hlr, flux=0.2, gsparams=gsp)
        gal = _shape(galsim.Add([d, b]), e)
        re = hlr / 1.678
    else:
        raise ValueError(family)
    return gal, re


def stamp_size(re):
    return 64 if 18 * re / PIXEL_SCALE <= 64 else 96


def galaxy_job(args):
    """Every stamp of one galaxy, measured: a dict of arrays (rotation x shear x snr)."""
    (family, k, seed, gmag, snrs, metacal_noisy, psf_image, psf_threshold, map_only,
     template) = args
    import galsim

    import lensmc
    from lensmc.metacal import MetacalConfig, MetacalStamp, metacal_fit, metacal_versions

    gal, re = draw_family(family, k, seed, bank_settings(template))
    n = stamp_size(re)
    wcs = galsim.JacobianWCS(*JACOBIAN.ravel())
    psf = galsim.InterpolatedImage(
        galsim.Image(psf_image, wcs=galsim.JacobianWCS(*(JACOBIAN / OVERSAMPLING).ravel())),
        x_interpolant="lanczos11")
    gsp = galsim.GSParams(folding_threshold=1e-3, maxk_threshold=1e-4)
    bank = lensmc.TemplateBank(**(template or {}))
    conv = lensmc.PSFConvolver(psf_image, stamp_size=n, oversampling=OVERSAMPLING)
    mcmc = lensmc.MeasureConfig()
    mcmc.seed = seed
    map_cfg = lensmc.MeasureConfig()
    map_cfg.seed = seed
    map_cfg.map_only = True
    rng = np.random.default_rng([seed, 99, FAMILIES.index(rng_family(family)), k])
    centre = (n - 1) / 2.0
    shape = (len(snrs), ROTATIONS, len(SHEARS))
    out = {key: np.full(shape + (2,), np.nan) for key in ("e_mcmc", "e_map", "mc_e_mcmc",
                                                          "mc_e_map")}
    out.update({key: np.full(shape + (2, 2), np.nan) for key in ("mc_R_mcmc", "mc_R_map")})
    out["flags"] = np.zeros(shape, dtype=np.int64)
    cpu = {"fit": 0.0, "metacal": 0.0, "fits": 0, "metacals": 0}
    for r in range(ROTATIONS):
        rotated = gal.rotate(r * 45.0 * galsim.degrees)
        offset = rng.uniform(-0.5, 0.5, 2)
        images = []
        for s1, s2 in SHEARS:
            image = galsim.ImageD(n, n, wcs=wcs)
            galsim.Convolve(rotated.shear(g1=s1 * gmag, g2=s2 * gmag), psf,
                            gsparams=gsp).drawImage(image, method="auto", offset=offset)
            images.append(image.array.copy())
        unit_norm = math.sqrt(float(np.sum(images[0] ** 2)))
        for a, snr in enumerate(snrs):
            noiseless = not math.isfinite(snr)
            # Noiseless stamps are weighted as if at SNR 1000 (the weight only scales chi^2).
            flux = (1000.0 if noiseless else snr) / unit_norm
            noise = [rng.standard_normal((n, n)) for _ in range(2)]  # one per shear axis
            for s, (s1, s2) in enumerate(SHEARS):
                data = flux * images[s]
                if not noiseless:
                    data = data + noise[0 if s1 else 1]
                weight = np.ones((n, n))
                ident = 1000 * k + 10 * r + (0 if s1 else 1)  # shared by +g and -g
                t0 = time.process_time()
                exposure = lensmc.Exposure(data, weight, conv, JACOBIAN,
                                           [(centre + offset[0], centre + offset[1])])
                m_map = lensmc.measure_group([exposure], [ident], bank, map_cfg)[0]
                m_mcmc = m_map if map_only else \
                    lensmc.measure_group([exposure], [ident], bank, mcmc)[0]
                cpu["fit"] += time.process_time() - t0
                cpu["fits"] += 1
                if not map_only:
                    out["e_mcmc"][a, r, s] = (m_mcmc["e1"], m_mcmc["e2"])
                out["e_map"][a, r, s] = (m_map["map"][0], m_map["map"][1])
                out["flags"][a, r, s] = m_mcmc["flags"]
                if noiseless or metacal_noisy:
                    t0 = time.process_time()
                    stamp = MetacalStamp(data, weight, psf_image, JACOBIAN,
                                         [(centre + offset[0], centre + offset[1])])
                    versions = metacal_versions([stamp], [ident],
                                                MetacalConfig(fix_noise=not noiseless,
                                                              psf_threshold=psf_threshold),
                                                seed)
                    for key, cfg in (("map", map_cfg),) if map_only else \
                            (("mcmc", mcmc), ("map", map_cfg)):
                        res = metacal_fit(versions, [ident], bank, cfg)[0]
                        if key == "mcmc":
                            out["mc_e_mcmc"][a, r, s], out["mc_R_mcmc"][a, r, s] = res.e, res.R
                        else:
                            out["mc_e_map"][a, r, s], out["mc_R_map"][a, r, s] = \
                                res.e_map, res.R_map
                    cpu["metacal"] += time.process_time() - t0
                    cpu["metacals"] += 1
    out["cpu"] = cpu
    out["re"] = re
    return family, k, out


def ring_bias(e, gmag, R=None):
    """m1, m2, c1, c2 of a pooled ring: e has shape (galaxies, rotations, 4 shears, 2)."""
    mean = np.nanmean(e, axis=(0, 1))  # (4 shears, 2)
    if R is not None:
        R_mean = np.nanmean(R, axis=(0, 1, 2))
        mean = np.linalg.solve(R_mean, mean.T).T
    m1 = (mean[0, 0] - mean[1, 0]) / (2 * gmag) - 1
    m2 = (mean[2, 1] - mean[3, 1]) / (2 * gmag) - 1
    c1 = 0.5 * (mean[2, 0] + mean[3, 0])  # e1 under a pure g2 shear, and vice versa
    c2 = 0.5 * (mean[0, 1] + mean[1, 1])
    return np.array([m1, m2, c1, c2])


def jackknife(e, gmag, R=None):
    """Ring bias and its jackknife error over galaxies."""
    full = ring_bias(e, gmag, R)
    n = e.shape[0]
    if n < 2:
        return full, np.full(4, np.nan)
    parts = np.array([ring_bias(np.delete(e, i, 0), gmag,
                                None if R is None else np.delete(R, i, 0)) for i in range(n)])
    err = np.sqrt((n - 1) / n * np.sum((parts - parts.mean(axis=0)) ** 2, axis=0))
    return full, err


def analyse(results, snrs, gmag):
    rows = []
    for family in FAMILIES:
        outs = [o for (f, _, o) in results if f == family]
        if not outs:
            continue
        stack = {key: np.stack([o[key] for o in outs]) for key in outs[0] if key not in
                 ("cpu", "re")}
        cpu = {key: sum(o["cpu"][key] for o in outs) for key in outs[0]["cpu"]}
        for a, snr in enumerate(snrs):
            for est in ("map", "mcmc"):
                e = stack[f"e_{est}"][:, a]
                if not np.any(np.isfinite(e)):  # --map-only
                    continue
                value, err = jackknife(e, gmag)
                row = {"family": family, "snr": snr, "estimator": est, "calibrated": False,
                       "bias": value.tolist(), "error": err.tolist(),
                       "flagged": float(np.mean(stack["flags"][:, a] != 0)),
                       "cpu_per_fit": cpu["fit"] / max(cpu["fits"], 1) / 2}
                rows.append(row)
                mc_e, mc_R = stack[f"mc_e_{est}"][:, a], stack[f"mc_R_{est}"][:, a]
                if np.any(np.isfinite(mc_R)):
                    value, err = jackknife(mc_e, gmag, mc_R)
                    R_mean = np.nanmean(mc_R, axis=(0, 1, 2))
                    rows.append({"family": family, "snr": snr, "estimator": est,
                                 "calibrated": True, "bias": value.tolist(),
                                 "error": err.tolist(), "R11": float(R_mean[0, 0]),
                                 "R22": float(R_mean[1, 1]),
                                 "failed": float(np.mean(~np.isfinite(mc_R[..., 0, 0]))),
                                 "cpu_per_object": cpu["metacal"] / max(cpu["metacals"], 1),
                                 "rms_e_added": float(np.nanstd(mc_e - stack[f"e_{est}"][:, a]))})
    return rows


def print_table(rows):
    print("| family | SNR | estimator | metacal | m1 (1e-3) | m2 (1e-3) | c1 (1e-3) | c2 (1e-3) "
          "| <R11> | <R22> |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        cells = [f"{1e3 * v:+.2f} ± {1e3 * s:.2f}" for v, s in zip(row["bias"], row["error"])]
        r11 = f"{row['R11']:.4f}" if "R11" in row else ""
        r22 = f"{row['R22']:.4f}" if "R22" in row else ""
        snr = "∞" if not math.isfinite(row["snr"]) else f"{row['snr']:g}"
        est = "MAP" if row["estimator"] == "map" else "mean"
        print(f"| {row['family']} | {snr} | {est} | {'yes' if row['calibrated'] else 'no'} | "
              + " | ".join(cells) + f" | {r11} | {r22} |")


def plot(rows, path):
    from lensmc.plots import plot_model_bias

    for snr in sorted({r["snr"] for r in rows}, reverse=True):
        if any(r["calibrated"] for r in rows if r["snr"] == snr):
            target = path if math.isinf(snr) else path.with_name(
                f"{path.stem}_snr{snr:g}{path.suffix}")
            plot_model_bias(rows, target, snr=snr)
            log(f"figure: {target}")


def main(argv=None):
    from lensmc.metacal import MetacalConfig

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--galaxies", type=int, default=3, help="galaxies per family (3)")
    parser.add_argument("--quick", action="store_true", help="2 galaxies per family")
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    parser.add_argument("--snr", nargs="+", type=float, default=[math.inf, 50.0, 20.0])
    parser.add_argument("--gmag", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--metacal-noisy", action="store_true",
                        help="metacal on the noisy levels too (5x the cost there)")
    parser.add_argument("--psf-threshold", type=float, default=MetacalConfig().psf_threshold,
                        help="MetacalConfig.psf_threshold: where the PSF's band ends for the "
                             "aliasing rule (a larger value, a smaller reconvolution PSF)")
    parser.add_argument("--map-only", action="store_true",
                        help="MAP fits only (no posterior-mean rows; ~3x faster)")
    parser.add_argument("--template", nargs="+", metavar="NAME=VALUE",
                        help="TemplateBank settings of the fits (and of the matched family), "
                             f"NAME in {', '.join(TEMPLATE_FIELDS)}; default the bank's")
    parser.add_argument("--grid", nargs="+", metavar="NAME=V1,V2",
                        help="fit every combination of these template settings (noiseless "
                             "MAP only; the paper's model is always included as reference) "
                             "and rank them (model_bias_grid.py)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plot", type=Path, help="figure of m per family (PNG)")
    parser.add_argument("--from-json", type=Path, help="only re-print and plot a saved run")
    args = parser.parse_args(argv)
    if args.from_json:
        saved = json.loads(args.from_json.read_text())
        rows = saved["rows"]
        for r in rows:
            r["snr"] = float(r["snr"])
        print_table(rows)
        if args.plot:
            plot(rows, args.plot)
        return
    n = 2 if args.quick else args.galaxies
    log(f"load average at start: {os.getloadavg()}")
    psf_image = make_psf()
    if args.grid:
        return run_grid(args, n, psf_image)
    import model_bias_grid

    template = {k: float(v) for k, v in model_bias_grid.parse_settings(args.template).items()}
    jobs = [(f, k, args.seed, args.gmag, tuple(args.snr), args.metacal_noisy, psf_image,
             args.psf_threshold, args.map_only, template)
            for f in args.families for k in range(n)]
    t0 = time.perf_counter()
    results = []
    if args.workers > 1:
        import multiprocessing

        with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for r in pool.map(galaxy_job, jobs):
                results.append(r)
                log(f"{r[0]} {r[1]} done at {time.perf_counter() - t0:.0f} s")
    else:
        for job in jobs:
            results.append(galaxy_job(job))
            log(f"{job[0]} {job[1]} done at {time.perf_counter() - t0:.0f} s")
    rows = analyse(results, tuple(args.snr), args.gmag)
    print_table(rows)
    wall = time.perf_counter() - t0
    log(f"wall {wall:.0f} s; load average at end: {os.getloadavg()}")
    path = args.json or BUILD / f"model_bias_n{n}_seed{args.seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"rows": rows, "galaxies": n, "gmag": args.gmag,
                                "snr": [s if math.isfinite(s) else "inf" for s in args.snr],
                                "wall_seconds": wall, "load": os.getloadavg()}, indent=1))
    log(f"results: {path}")
    if args.plot:
        plot(rows, args.plot)


def _run_jobs(function, jobs, workers):
    t0 = time.perf_counter()
    results = []
    if workers > 1:
        import multiprocessing

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for r in pool.map(function, jobs):
                results.append(r)
                log(f"{r[0]} {r[1]} done at {time.perf_counter() - t0:.0f} s")
    else:
        for job in jobs:
            results.append(function(job))
            log(f"{job[0]} {job[1]} done at {time.perf_counter() - t0:.0f} s")
    return results


def run_grid(args, n, psf_image):
    """``--grid``: every candidate on the same noiseless galaxies, MAP; ranking and costs."""
    import model_bias_grid as grid

    base = bank_settings(grid.parse_settings(args.template))
    candidates = [{**base, **combo} for combo in grid.parse_grid(args.grid)]
    paper = {**base, **PAPER_MODEL}
    candidates = [paper] + [c for c in candidates if c != paper]
    log(f"{len(candidates)} candidates x {len(args.families)} families x {n} galaxies")
    t0 = time.perf_counter()
    jobs = [(f, k, args.seed, args.gmag, psf_image, candidates)
            for f in args.families for k in range(n)]
    results = _run_jobs(grid.grid_galaxy_job, jobs, args.workers)
    wall = time.perf_counter() - t0
    rows = grid.analyse_grid(results, candidates, args.gmag, reference=0)
    ranking = grid.rank(rows, [f for f in args.families if f in grid.RULE_FAMILIES])
    costs = {grid.label(c): grid.candidate_cost(c, psf_image) for c in candidates}
    grid.print_grid(rows, ranking, costs)
    log(f"wall {wall:.0f} s; load average at end: {os.getloadavg()}")
    path = args.json or BUILD / f"model_bias_grid_n{n}_seed{args.seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"rows": rows, "ranking": ranking, "costs": costs,
                                "galaxies": n, "gmag": args.gmag, "wall_seconds": wall,
                                "load": os.getloadavg()}, indent=1))
    log(f"results: {path}")


if __name__ == "__main__":
    main()
