"""Are the reported ellipticity errors calibrated? Pull rms per SNR bin on GalSim galaxies.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    .venv/bin/python benchmarks/pull_calibration.py --quick     # ~300 objects, ~1-2 min
    .venv/bin/python benchmarks/pull_calibration.py             # 2400 isolated + 300 pairs

A benchmark, not a test. Target (issue "Every catalogue row honest", deliverable 3): the
pull rms of (e_hat - e_true) / sigma within 1.00 +- 0.05 in each SNR bin from 10 to 500,
and for group members, with sigma^2 = E1_VAR or E2_VAR.

Simulation (GalSim, an independent renderer; matched model): an exponential disc truncated
at 4.5 r_e plus an n = 1 Sersic bulge (r_h = 0.15 r_e, b = 2n - 0.331, truncated at 4.5 r_h),
B/T uniform in 0-0.5; r_e (intrinsic semi-major axis) 30 % uniform in 0.11-0.16", the rest
log-uniform in 0.16-0.6"; intrinsic e1, e2 ~ N(0, 0.25) with |e| < 0.8, applied as
``shear(e).dilate(sqrt((1-|e|)/(1+|e|)))``; then a shear of modulus 0.02 at a random angle;
an obscured Airy PSF (800 nm, 1.2 m, 30 %) and the pixel (``method='auto'``); 0.1" pixels;
uniform Gaussian noise sigma = 1 with weight 1/sigma^2; optimal SNR log-uniform in 10-500;
a sub-pixel offset per object, the true position given as the nominal one. Each object is
drawn on its own stamp, the smallest of 64, 96, 128, 192 px spanning 18 true r_e.

Group members: pairs of such galaxies 0.5-1.0" apart (friends at the 1" linking length),
each with its own SNR and shape, drawn on one stamp and measured jointly (one
``measure_group`` call with two positions).

Truth: e_true = (e + g) / (1 + g* e), the sheared intrinsic ellipticity of the model both
GalSim and the fit use, which is what the posterior is a posterior for.

Measurement: ``measure_group`` with the default MeasureConfig (tempered MCMC, 500 + 200)
and with ``map_only=True`` (Laplace covariance at the MAP), ``seed = --seed``, one id per
object, over ``--workers`` spawned processes (the result does not depend on their number).

Analysis, per mode and SNR bin (true SNR 10-20-40-80-160-320-500; pairs in one bin of
their own): pull p = (e_hat - e_true) / sqrt(E_VAR_i) for both components, all objects
that are not flagged as failures. Reported: "pull rms" = sqrt(mean p^2), the figure the
target is about; "mean pull", the noise bias in units of sigma (mean over objects of the
per-component p, whose sign is random with the shape so it only shows a bias along e);
"centred rms" = the rms of p about a noise-bias model: e_hat - e_true is regressed on
e_true per bin (slope and offset, the linear noise bias m_n e + c_n), and the pull is
computed from the residual, which removes the part of the scatter that is a bias. When
"pull rms" and "centred rms" agree, noise bias does not inflate the pulls. The error on an
rms is 1/sqrt(2 n_samples) times the rms (Gaussian), shown next to it. Also the median
effective sample size of the chain (e1, e2), the median of the Monte Carlo term's share of
E_VAR, and the rms of the MAP pulls for the same objects.
"""

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "bench-pulls"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
os.environ.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

import numpy as np  # noqa: E402

PIXEL_SCALE = 0.1
OVERSAMPLING = 3
SIGMA = 1.0
WAVELENGTH_NM, DIAMETER_M, OBSCURATION = 800.0, 1.2, 0.3
DISC_TRUNCATION, BULGE_RATIO, BULGE_TRUNCATION = 4.5, 0.15, 4.5
BULGE_B = 2 * 1.0 - 0.331
SNR_RANGE = (10.0, 500.0)
SNR_EDGES = (10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 500.0)
STAMPS = (64, 96, 128, 192)
SMALL_FRACTION, SMALL_RANGE, LARGE_RANGE = 0.3, (0.11, 0.16), (0.16, 0.6)
E_SIGMA, E_LIMIT, GMAG = 0.25, 0.8, 0.02
PAIR_SEPARATION = (0.5, 1.0)  # arcsec
JACOBIAN = ((PIXEL_SCALE, 0.0), (0.0, PIXEL_SCALE))
#: Measurement modes: the default MCMC and MAP, the candidate default (SLSQP optimiser and
#: the Laplace-importance sampler, the tempered MCMC its fallback), its MAP, the candidate
#: with a single importance stage (importance_adapt_stages = 0), and a
#: reference tempered chain of 10x the default burn-in and samples.
ALL_MODES = ("mcmc", "map", "candidate", "candidate_map", "candidate_1stage", "reference")
MODES = ("mcmc", "map")

_WORKER = {}


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def stamp_for(extent_px):
    """The smallest stamp side of STAMPS that is at least `extent_px`."""
    for s in STAMPS:
        if s >= extent_px:
            return s
    return STAMPS[-1]


def draw_shape(rng):
    """(r_e, B/T, SNR, intrinsic e, shear g) of one galaxy."""
    if rng.random() < SMALL_FRACTION:
        re = rng.uniform(*SMALL_RANGE)
    else:
        re = math.exp(rng.uniform(math.log(LARGE_RANGE[0]), math.log(LARGE_RANGE[1])))
    bt = rng.uniform(0.0, 0.5)
    snr = math.exp(rng.uniform(math.log(SNR_RANGE[0]), math.log(SNR_RANGE[1])))
    while True:
        e = complex(*rng.normal(0.0, E_SIGMA, 2))
        if abs(e) < E_LIMIT:
            break
    g = GMAG * np.exp(2j * rng.uniform(0.0, math.pi))
    return re, bt, snr, e, complex(g)


def galsim_profile(galsim, re, bt, e, g):
    rh = BULGE_RATIO * re
    disc = galsim.Sersic(n=1, scale_radius=re, trunc=DISC_TRUNCATION * re)
    bulge = galsim.Sersic(n=1, scale_radius=rh / BULGE_B, trunc=BULGE_TRUNCATION * rh)
    a = abs(e)
    gal = galsim.Add([(1.0 - bt) * disc, bt * bulge])
    return gal.shear(g1=e.real, g2=e.imag).dilate(math.sqrt((1 - a) / (1 + a))).shear(
        g1=g.real, g2=g.imag)


def mode_config(lensmc, mode, seed, samples=0):
    """The MeasureConfig of a measurement mode (see ALL_MODES)."""
    config = lensmc.MeasureConfig()
    config.seed = seed
    config.map_only = mode in ("map", "candidate_map")
    if samples > 0:
        config.sampler.samples = samples
    if mode.startswith("candidate"):
        config.optimiser.gradient_algorithm = lensmc._core.GradientAlgorithm.slsqp
        config.sampler.kind = lensmc._core.SamplerKind.laplace_importance
    if mode == "candidate_1stage":
        config.sampler.importance_adapt_stages = 0
    if mode == "reference":
        for field in ("burn_in", "samples", "cool_steps", "adapt_every"):
            setattr(config.sampler, field, 10 * getattr(config.sampler, field))
    return config


def init_worker(seed, samples=0, modes=MODES):
    import galsim
    import lensmc

    psf = galsim.Airy(lam=WAVELENGTH_NM, diam=DIAMETER_M, obscuration=OBSCURATION,
                      scale_unit=galsim.arcsec)
    convolvers = {}
    for size in STAMPS:
        n = OVERSAMPLING * size + 1  # odd: centred on its central sample
        image = psf.drawImage(nx=n, ny=n, scale=PIXEL_SCALE / OVERSAMPLING,
                              method="no_pixel").array.astype(np.float64)
        convolvers[size] = lensmc.PSFConvolver(image / image.sum(), size,
                                               oversampling=OVERSAMPLING)
    configs = {mode: mode_config(lensmc, mode, seed, samples) for mode in modes}
    # The galaxies are the paper's model (DISC_TRUNCATION above): fit that model, so that
    # the set stays matched (whatever the default).
    _WORKER.update(galsim=galsim, lensmc=lensmc, psf=psf, convolvers=convolvers,
                   configs=configs, bank=lensmc.TemplateBank.preset("paper"), seed=seed)


def measure_case(case):
    """Draw and measure case (kind, k): one isolated galaxy or one pair; rows per object."""
    kind, k = case
    w = _WORKER
    galsim, lensmc = w["galsim"], w["lensmc"]
    rng = np.random.default_rng([w["seed"], 0 if kind == "single" else 1, k])
    members = 1 if kind == "single" else 2
    shapes = [draw_shape(rng) for _ in range(members)]
    # Offsets from the stamp centre (arcsec): sub-pixel for a single, +-half the separation
    # along a random direction (plus a sub-pixel shift) for a pair.
    shift = rng.uniform(-0.5, 0.5, 2) * PIXEL_SCALE
    if members == 1:
        offsets = [shift]
    else:
        sep = rng.uniform(*PAIR_SEPARATION)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        half = 0.5 * sep * np.array([math.cos(phi), math.sin(phi)])
        offsets = [shift + half, shift - half]
    # 18 r_e around each member (the stamp rule of the pipeline), never below 64 px.
    span = max(18.0 * s[0] / PIXEL_SCALE + 2.0 * np.abs(o).max() / PIXEL_SCALE
               for s, o in zip(shapes, offsets))
    size = stamp_for(max(span, 64.0))
    image = np.zeros((size, size))
    truth = []
    for (re, bt, snr, e, g), off in zip(shapes, offsets):
        profile = galsim.Convolve(galsim_profile(galsim, re, bt, e, g), w["psf"])
        one = galsim.ImageD(size, size, scale=PIXEL_SCALE)
        # The stamp's 0-based pixel x has GalSim true centre (size + 1) / 2 in 1-based pixels,
        # i.e. size / 2 - 1/2 0-based: position = size / 2 - 1/2 + offset / pixel.
        profile.drawImage(one, method="auto", offset=(off[0] / PIXEL_SCALE, off[1] / PIXEL_SCALE))
        unit = one.array
        flux = snr * SIGMA / math.sqrt(float(np.sum(unit ** 2)))
        image += flux * unit
        e_true = (e + g) / (1 + np.conj(g) * e)
        x = size / 2 - 0.5 + off[0] / PIXEL_SCALE
        y = size / 2 - 0.5 + off[1] / PIXEL_SCALE
        truth.append({"e1_true": e_true.real, "e2_true": e_true.imag, "snr_true": snr,
                      "re_true": re, "bt_true": bt, "x": x, "y": y})
    image += rng.normal(0.0, SIGMA, image.shape)
    weight = np.full_like(image, 1.0 / SIGMA ** 2)
    ids = [1_000_000 * (0 if kind == "single" else 1) + members * k + j + 1
           for j in range(members)]
    exposure = lensmc.Exposure(image, weight, w["convolvers"][size], JACOBIAN,
                               [(t["x"], t["y"]) for t in truth])
    rows = [dict(t, kind=kind, case=k, id=i, stamp=size) for t, i in zip(truth, ids)]
    for mode, config in w["configs"].items():
        t0 = time.process_time()
        try:
            results = lensmc.measure_group([exposure], ids, w["bank"], config)
        except Exception as exc:  # a failure is a result
            log(f"{kind} {k} {mode}: {type(exc).__name__}: {exc}")
            results = [{} for _ in ids]
        cpu = (time.process_time() - t0) / members
        for row, r in zip(rows, results):
            cov = np.asarray(r.get("e_covariance", np.full((2, 2), np.nan)), dtype=float)
            ess = np.asarray(r.get("effective_samples", [np.nan, np.nan]), dtype=float)
            row.update({f"{mode}_e1": float(r.get("e1", math.nan)),
                        f"{mode}_e2": float(r.get("e2", math.nan)),
                        f"{mode}_var1": float(cov[0, 0]), f"{mode}_var2": float(cov[1, 1]),
                        f"{mode}_ess1": float(ess[0]) if ess.size > 1 else math.nan,
                        f"{mode}_ess2": float(ess[1]) if ess.size > 1 else math.nan,
                        f"{mode}_flags": int(r.get("flags", -1)), f"{mode}_cpu": cpu})
    return rows


def run(cases, seed, workers, samples=0, modes=MODES):
    t0 = time.perf_counter()
    rows = []
    if workers <= 1:
        init_worker(seed, samples, modes)
        results = map(measure_case, cases)
        pool = None
    else:
        pool = multiprocessing.get_context("spawn").Pool(workers, initializer=init_worker,
                                                         initargs=(seed, samples, modes))
        results = pool.imap(measure_case, cases, chunksize=4)
    every = max(1, len(cases) // 20)
    try:
        for i, case_rows in enumerate(results, 1):
            rows.extend(case_rows)
            if i % every == 0:
                log(f"  {i}/{len(cases)} cases, {time.perf_counter() - t0:.0f} s, "
                    f"load {os.getloadavg()[0]:.1f}")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return rows, time.perf_counter() - t0


#: Flags whose rows have no usable estimate or error (SAMPLER_FAILED and the like) are
#: recognised by a non-finite estimate or variance instead of by bit, so that the analysis
#: does not depend on the flag table's layout.
def pull_stats(rows, mode):
    """Pull statistics of the rows: dict with n, rms, error, mean, centred rms."""
    if not rows:
        return {"n": 0, "failed": 0}
    e = np.array([[r[f"{mode}_e1"], r[f"{mode}_e2"]] for r in rows])
    v = np.array([[r[f"{mode}_var1"], r[f"{mode}_var2"]] for r in rows])
    t = np.array([[r["e1_true"], r["e2_true"]] for r in rows])
    ok = np.all(np.isfinite(e) & np.isfinite(v) & (v > 0), axis=1)
    e, v, t = e[ok], v[ok], t[ok]
    out = {"n": int(ok.sum()), "failed": int((~ok).sum())}
    if out["n"] < 3:
        return out
    pulls = (e - t) / np.sqrt(v)
    rms = float(np.sqrt(np.mean(pulls ** 2)))
    # The linear noise-bias model e_hat - e_true = m_n e_true + c_n per component, fitted
    # with weights 1/var; the centred pulls are of the residual about it.
    centred = np.empty_like(pulls)
    for c in range(2):
        a = np.column_stack([t[:, c], np.ones(len(t))]) / np.sqrt(v[:, c])[:, None]
        coef, *_ = np.linalg.lstsq(a, (e[:, c] - t[:, c]) / np.sqrt(v[:, c]), rcond=None)
        centred[:, c] = (e[:, c] - t[:, c] - coef[0] * t[:, c] - coef[1]) / np.sqrt(v[:, c])
    out.update(rms=rms, rms_err=rms / math.sqrt(2 * pulls.size),
               centred_rms=float(np.sqrt(np.mean(centred ** 2))),
               mean=float(np.mean(pulls)), max_abs=float(np.max(np.abs(pulls))),
               frac_3sigma=float(np.mean(np.abs(pulls) > 3)))
    if not mode.endswith("map"):
        ess = np.array([[r[f"{mode}_ess1"], r[f"{mode}_ess2"]] for r in rows])[ok]
        cpu = np.array([r[f"{mode}_cpu"] for r in rows])[ok]
        out["median_ess"] = float(np.nanmedian(ess))
        out["ess_per_second"] = [float(np.nanmedian(ess[:, c] / cpu)) for c in range(2)]
        bit = 1 << 15  # IMPORTANCE_FALLBACK (flags.hpp)
        flags = np.array([r[f"{mode}_flags"] for r in rows])[ok]
        out["importance_fallbacks"] = int(np.sum((flags & bit) != 0))
    return out


def analyse(rows, modes=MODES):
    singles = [r for r in rows if r["kind"] == "single"]
    pairs = [r for r in rows if r["kind"] == "pair"]
    table = []
    for lo, hi in zip(SNR_EDGES[:-1], SNR_EDGES[1:]):
        sel = [r for r in singles if lo <= r["snr_true"] < hi]
        table.append({"bin": f"{lo:g}-{hi:g}", **{m: pull_stats(sel, m) for m in modes}})
    table.append({"bin": "all isolated", **{m: pull_stats(singles, m) for m in modes}})
    if pairs:
        table.append({"bin": "pair members", **{m: pull_stats(pairs, m) for m in modes}})
    cpu = {m: float(np.mean([r[f"{m}_cpu"] for r in rows])) for m in modes}
    return {"table": table, "cpu_per_object": cpu, "objects": len(rows), "modes": list(modes)}


def markdown_modes(summary):
    """One table per mode: pull rms per SNR bin, ESS and fallbacks (any set of modes)."""
    lines = []
    for mode in summary["modes"]:
        lines += ["", f"{mode}:", "", "| SNR | n | pull rms | centred | mean pull | median ESS | "
                  "ESS/s e1, e2 | importance fallbacks |", "|---|---|---|---|---|---|---|---|"]
        for row in summary["table"]:
            a = row[mode]
            if "rms" not in a:
                continue
            eps = a.get("ess_per_second")
            lines.append(f"| {row['bin']} | {a['n']} | {a['rms']:.3f} ± {a['rms_err']:.3f} | "
                         f"{a['centred_rms']:.3f} | {a['mean']:+.3f} | "
                         f"{a.get('median_ess', math.nan):.0f} | "
                         f"{'-' if eps is None else f'{eps[0]:.0f}, {eps[1]:.0f}'} | "
                         f"{a.get('importance_fallbacks', '-')} |")
    lines.append("")
    lines.append("CPU per object: " + ", ".join(
        f"{m} {c:.3f} s" for m, c in summary["cpu_per_object"].items()))
    return "\n".join(lines)


def against_reference(rows, modes):
    """Posterior mean and variance of each mode against the reference chain, per SNR bin:
    rms of (mean - reference mean) / reference sigma and median variance ratio."""
    lines = ["| mode | SNR | n | pull rms e1 | pull rms e2 | var ratio e1 | var ratio e2 |",
             "|---|---|---|---|---|---|---|"]
    for mode in modes:
        if mode == "reference" or mode.endswith("map"):
            continue
        for lo, hi in list(zip(SNR_EDGES[:-1], SNR_EDGES[1:])) + [(SNR_EDGES[0], SNR_EDGES[-1])]:
            sel = [r for r in rows if r["kind"] == "single" and lo <= r["snr_true"] < hi]
            if len(sel) < 2:
                continue
            e = np.array([[r[f"{mode}_e{c}"] for c in (1, 2)] for r in sel])
            v = np.array([[r[f"{mode}_var{c}"] for c in (1, 2)] for r in sel])
            re_ = np.array([[r[f"reference_e{c}"] for c in (1, 2)] for r in sel])
            rv = np.array([[r[f"reference_var{c}"] for c in (1, 2)] for r in sel])
            ok = np.all(np.isfinite(e) & np.isfinite(v) & np.isfinite(re_) & (rv > 0), axis=1)
            if ok.sum() < 2:
                continue
            pull = (e[ok] - re_[ok]) / np.sqrt(rv[ok])
            ratio = v[ok] / rv[ok]
            label = "all" if (lo, hi) == (SNR_EDGES[0], SNR_EDGES[-1]) else f"{lo:g}-{hi:g}"
            lines.append(f"| {mode} | {label} | {int(ok.sum())} | "
                         f"{np.sqrt(np.mean(pull[:, 0] ** 2)):.3f} | "
                         f"{np.sqrt(np.mean(pull[:, 1] ** 2)):.3f} | "
                         f"{np.median(ratio[:, 0]):.3f} | {np.median(ratio[:, 1]):.3f} |")
    return "\n".join(lines)


def markdown(summary):
    lines = ["| SNR | n | MCMC pull rms | MCMC centred | MCMC mean pull | median ESS | "
             "MAP pull rms | MAP centred |", "|---|---|---|---|---|---|---|---|"]
    for row in summary["table"]:
        a, b = row["mcmc"], row["map"]
        if "rms" not in a:
            continue
        lines.append(f"| {row['bin']} | {a['n']} | {a['rms']:.3f} ± {a['rms_err']:.3f} | "
                     f"{a['centred_rms']:.3f} | {a['mean']:+.3f} | {a.get('median_ess', math.nan):.0f} | "
                     f"{b.get('rms', math.nan):.3f} | {b.get('centred_rms', math.nan):.3f} |")
    cpu = summary["cpu_per_object"]
    lines.append("")
    lines.append(f"{summary['objects']} objects; CPU per object: MCMC {cpu['mcmc']:.3f} s, "
                 f"MAP {cpu['map']:.3f} s; wall {summary['wall']:.0f} s with "
                 f"{summary['workers']} workers, load {summary['load']}")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--singles", type=int, default=2400)
    parser.add_argument("--pairs", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="240 isolated objects, 30 pairs")
    parser.add_argument("--samples", type=int, default=0,
                        help="kept MCMC samples (default: the MeasureConfig default, 200)")
    parser.add_argument("--modes", default=",".join(MODES),
                        help="comma-separated measurement modes of " + ", ".join(ALL_MODES) +
                             " (default mcmc,map)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.quick:
        args.singles, args.pairs = 240, 30
    cases = [("single", k) for k in range(args.singles)] + [("pair", k) for k in range(args.pairs)]
    load_before = os.getloadavg()[0]
    modes = tuple(m for m in args.modes.split(",") if m)
    unknown = [m for m in modes if m not in ALL_MODES]
    if unknown:
        parser.error(f"--modes: unknown {unknown}; choose from {ALL_MODES}")
    rows, wall = run(cases, args.seed, args.workers, args.samples, modes)
    summary = analyse(rows, modes)
    summary.update(wall=wall, workers=args.workers, seed=args.seed, samples=args.samples,
                   load=f"{load_before:.1f} -> {os.getloadavg()[0]:.1f}")
    if set(modes) == set(MODES):
        print(markdown(summary))
    else:
        print(markdown_modes(summary))
        print(f"\n{summary['objects']} objects; wall {wall:.0f} s with {args.workers} workers, "
              f"load {summary['load']}")
    if "reference" in modes:
        print("\n" + against_reference(rows, modes))
    tag = "" if set(modes) == set(MODES) else "_" + "-".join(modes)
    path = args.json or BUILD / f"pulls_s{args.singles}_p{args.pairs}_seed{args.seed}{tag}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    log(f"wrote {path}")


if __name__ == "__main__":
    main()
