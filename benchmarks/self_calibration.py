"""Noise bias of faint matched-model galaxies, before and after the self-calibration.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    nice .venv/bin/python benchmarks/self_calibration.py --quick         # 24 galaxies
    nice .venv/bin/python benchmarks/self_calibration.py --galaxies 300 --realisations 8 \
        --gmag 0.1                                                      # the README's table
    .venv/bin/python benchmarks/self_calibration.py --reanalyse build/bench-self-calibration/objects.json

A benchmark, not a test. Target (issue "Model and noise bias", deliverable 3): on
matched-model sets at SNR 10-30 the noise bias in m of the MAP drops by at least 3x with
the self-calibration (``--calibrate self``, :mod:`lensmc.self_calibration`); and its cost.

Simulation (galaxies drawn with the model the fit uses): the PSF of ``noise_bias.py``
(diffraction, isophote ellipticity (0.04, -0.02), 0.1"/px, oversampled 3x), 48 x 48 px
stamps, r_e log-uniform 0.15-0.35", B/T uniform 0-0.5, intrinsic e ~ N(0, 0.25) per
component (|e| < 0.8), a sub-pixel offset, and the flux from the SNR (log-uniform in
--snr, default 10-30) with SNR = flux sqrt(sum p^2) / sigma. Gaussian noise of known
sigma, exact background, uniform weight 1/sigma^2: the engine's own noise bias, nothing
of the pipeline's background or noise estimates.

Each galaxy gives 4 objects, its intrinsic ellipticity and the 90-degree rotation under
+g and -g (|g| = --gmag, random angle). The four share one noise field and one engine id,
and their self-calibrations share their K noise fields (``noise_seed`` = the galaxy), so the
noise cancels to first order in the +g/-g difference: m is measured from the per-galaxy
twin differences of e - e_true (``noise_bias.twin_bias``).

Measured per object: the MAP (default MeasureConfig, ``map_only``) and
:func:`lensmc.self_calibration.self_calibrate` with K = --realisations; the corrected
ellipticity for smaller K is formed from the first K realisations (the streams are nested:
realisation k is seeded from (seed, id, k) whatever K is). m is given on the galaxies whose
four objects were all self-calibrated (the same galaxies before and after), and the
uncalibrated m also on all galaxies. "change" is the m of (self-calibrated - MAP) on the
same pixels, the correction's own shear response (a much smaller error than either m).
m_e is the ellipticity's own multiplicative bias, the slope of e - e_true on e_true
(:func:`ellipticity_bias`).

Output: markdown on stdout, progress on stderr, per-object table and summary in
``build/bench-self-calibration/`` (``--json FILE`` for the summary).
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
BUILD = ROOT / "build" / "bench-self-calibration"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
os.environ.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from noise_bias import JACOBIAN, OBJECTS, OVERSAMPLING, PIXEL_SCALE, log, make_psf, twin_bias  # noqa: E402,E501

STAMP = 48
RE_RANGE = (0.15, 0.35)
BT_RANGE = (0.0, 0.5)
E_SIGMA, E_LIMIT = 0.25, 0.8

_W = {}


def init_worker(psf_image, seed, gmag, snr_range, realisations, at_truth=False):
    import lensmc
    from lensmc.self_calibration import SelfcalStamp

    bank = lensmc.TemplateBank()
    convolver = lensmc.PSFConvolver(psf_image, STAMP, oversampling=OVERSAMPLING)
    config = lensmc.MeasureConfig()
    config.seed = seed
    config.map_only = True
    _W.update(lensmc=lensmc, bank=bank, convolver=convolver, config=config, seed=seed,
              at_truth=at_truth, gmag=gmag, snr_range=snr_range, realisations=realisations,
              SelfcalStamp=SelfcalStamp,
              renderer=lensmc.GalaxyRenderer(bank, convolver, jacobian=JACOBIAN))


def draw_galaxy(seed, k, gmag, snr_range):
    rng = np.random.default_rng([seed, 7, k])
    re = math.exp(rng.uniform(*np.log(RE_RANGE)))
    bt = rng.uniform(*BT_RANGE)
    snr = math.exp(rng.uniform(*np.log(snr_range)))
    while True:
        e_int = complex(*rng.normal(0.0, E_SIGMA, 2))
        if abs(e_int) < E_LIMIT:
            break
    g = gmag * np.exp(2j * rng.uniform(0.0, math.pi))
    dx, dy = rng.uniform(-0.5, 0.5, 2)
    return re, bt, snr, e_int, complex(g), dx, dy


def measure_galaxy(k):
    """The 4 objects of galaxy k: truth, MAP, self-calibration samples and timings."""
    from lensmc.self_calibration import self_calibrate
    from lensmc.simulation import rotate_ellipticity, shear_ellipticity, sheared_size

    w, lensmc = _W, _W["lensmc"]
    re, bt, snr, e_int, g0, dx, dy = draw_galaxy(w["seed"], k, w["gmag"], w["snr_range"])
    z = np.random.default_rng([w["seed"], 8, k]).standard_normal((STAMP, STAMP))
    weight = np.ones((STAMP, STAMP))  # sigma = 1
    position = (STAMP // 2 + dx, STAMP // 2 + dy)
    stamp = w["SelfcalStamp"](weight, w["convolver"], np.array(JACOBIAN), np.array([position]))
    rows, flux = [], None
    for j, (rot, sign) in enumerate(OBJECTS):
        g = sign * g0
        e_c = complex(rotate_ellipticity(e_int, rot, 2))
        e_true = complex(shear_ellipticity(e_c, g))
        disc, bulge = w["renderer"].render(e1=e_true.real, e2=e_true.imag,
                                           re=float(sheared_size(re, e_c, e_true)),
                                           du=dx * PIXEL_SCALE, dv=dy * PIXEL_SCALE)
        unit = (1.0 - bt) * disc + bt * bulge
        if flux is None:  # the first object fixes the galaxy's flux from the SNR
            flux = snr / math.sqrt(float(np.sum(unit ** 2)))
        data = flux * unit + z
        t0 = time.perf_counter()
        exposure = lensmc.Exposure(data, weight, w["convolver"], JACOBIAN, [position])
        (r,) = lensmc.measure_group([exposure], [k], w["bank"], w["config"])
        t1 = time.perf_counter()
        model = r
        if w["at_truth"]:  # a diagnostic: the bias of the truth itself, E[e_MAP] - e_true
            size = float(sheared_size(re, e_c, e_true))
            model = dict(r, flags=0, map=[e_true.real, e_true.imag, size, 0.0, 0.0,
                                          (1.0 - bt) * flux, bt * flux])
        (s,) = self_calibrate([stamp], [k], [model], w["bank"], w["config"],
                              w["realisations"], noise_seed=k)
        t2 = time.perf_counter()
        samples = np.full((w["realisations"], 2), np.nan)
        samples[:len(s.samples)] = s.samples
        rows.append({"galaxy": k, "object": j, "g1": g.real, "g2": g.imag,
                     "e1_true": e_true.real, "e2_true": e_true.imag, "re": re, "bt": bt,
                     "snr": snr, "map_e1": float(model["map"][0]),
                     "map_e2": float(model["map"][1]),
                     "fit_e1": float(r["map"][0]), "fit_e2": float(r["map"][1]),
                     "flags": int(r["flags"]), "e_var": float(r["e_var"]),
                     "ok": bool(s.ok), "reason": s.reason, "nreal": int(s.realisations),
                     "error": float(s.error), "samples": samples.tolist(),
                     "t_fit": t1 - t0, "t_selfcal": t2 - t1})
    return rows


def table(rows, ks):
    """Columns of the per-object rows, with the corrected MAP for each K in `ks`."""
    t = {key: np.array([r[key] for r in rows]) for key in
         ("galaxy", "g1", "g2", "e1_true", "e2_true", "snr", "map_e1", "map_e2", "ok",
          "error", "t_fit", "t_selfcal", "e_var", "nreal")}
    samples = np.array([r["samples"] for r in rows])  # (objects, K, 2)
    for K in ks:
        part = samples[:, :K]
        enough = np.sum(np.all(np.isfinite(part), axis=2), axis=1) >= math.ceil(0.75 * K)
        bias = np.nanmean(part, axis=1) - np.column_stack([t["map_e1"], t["map_e2"]])
        t[f"ok{K}"] = t["ok"] & enough
        t[f"self{K}_e1"] = t["map_e1"] - bias[:, 0]
        t[f"self{K}_e2"] = t["map_e2"] - bias[:, 1]
    return t


def galaxies_all(t, key):
    n = t["galaxy"].max() + 1
    return np.asarray(t[key], dtype=bool).reshape(n, 4).all(axis=1)


def ellipticity_bias(t, key, select):
    """m_e, the slope of e - e_true on e_true over the objects of the selected galaxies
    (both components), with its error from the galaxies' scatter: how far the estimate
    shrinks (m_e < 0) or stretches each object's ellipticity. Far better measured than
    the shear's m (the lever arm is the intrinsic ellipticity, not g), and not the same
    quantity: m is the ensemble's response to a shear."""
    n = t["galaxy"].max() + 1
    num = np.zeros(n)
    den = np.zeros(n)
    for comp in ("e1", "e2"):
        truth = t[f"{comp}_true"].reshape(n, 4)
        err = t[f"{key}_{comp}"].reshape(n, 4) - truth
        num += np.sum(err * truth, axis=1)
        den += np.sum(truth * truth, axis=1)
    num, den = num[select], den[select]
    slope = float(np.sum(num) / np.sum(den))
    return {"m": slope, "m_err": float(math.sqrt(np.sum((num - slope * den) ** 2))
                                       / np.sum(den))}


def analyse(t, ks, snr_bins):
    out = {"all": {"map": twin_bias(t, "map")}}
    n = t["galaxy"].max() + 1
    snr = t["snr"].reshape(n, 4)[:, 0]
    for K in ks:
        sel = galaxies_all(t, f"ok{K}")
        entry = {"failed_objects": float(np.mean(~t[f"ok{K}"])),
                 "map": twin_bias(t, "map", sel), "self": twin_bias(t, f"self{K}", sel),
                 # m of the difference: same pixels, so its error is much smaller
                 "change": twin_bias(t, f"self{K}", sel, reference="map"),
                 "m_e_map": ellipticity_bias(t, "map", sel),
                 "m_e_self": ellipticity_bias(t, f"self{K}", sel)}
        for lo, hi in zip(snr_bins[:-1], snr_bins[1:]):
            band = sel & (snr >= lo) & (snr < hi)
            entry[f"snr_{lo:g}_{hi:g}"] = {"map": twin_bias(t, "map", band),
                                           "self": twin_bias(t, f"self{K}", band),
                                           "m_e_map": ellipticity_bias(t, "map", band),
                                           "m_e_self": ellipticity_bias(t, f"self{K}",
                                                                        band)}
        out[f"K{K}"] = entry
    out["t_fit_ms"] = 1e3 * float(np.mean(t["t_fit"]))
    out["t_selfcal_ms"] = 1e3 * float(np.mean(t["t_selfcal"]))
    spread = np.sqrt(t["error"] ** 2 * t["nreal"] / t["e_var"])
    out["spread_over_sigma_median"] = float(np.nanmedian(spread[t["ok"]]))
    return out


def fmt(b, scale=1e3):
    return f"{b['m'] * scale:+.1f} ± {b['m_err'] * scale:.1f}"


def markdown(summary, args, ks, snr_bins, wall):
    lines = [f"{args.galaxies} galaxies x 4 objects, SNR {args.snr[0]:g}-{args.snr[1]:g}, "
             f"|g| = {args.gmag:g}, K up to {args.realisations}, {args.workers} workers, "
             f"wall {wall:.0f} s, load {os.getloadavg()[0]:.1f}", "",
             f"MAP on all galaxies: m = {fmt(summary['all']['map'])} (x1e-3)", "",
             "| K | failed objects | m MAP (1e-3) | m self-cal (1e-3) | change (1e-3) | "
             "m_e MAP (1e-3) | m_e self-cal (1e-3) |", "|---|---|---|---|---|---|---|"]
    for K in ks:
        e = summary[f"K{K}"]
        lines.append(f"| {K} | {100 * e['failed_objects']:.1f}% | {fmt(e['map'])} | "
                     f"{fmt(e['self'])} | {fmt(e['change'])} | {fmt(e['m_e_map'])} | "
                     f"{fmt(e['m_e_self'])} |")
    lines += ["", "By SNR (K = %d):" % ks[-1], "",
              "| SNR | m MAP (1e-3) | m self-cal (1e-3) | m_e MAP (1e-3) | m_e self-cal (1e-3) |",
              "|---|---|---|---|---|"]
    for lo, hi in zip(snr_bins[:-1], snr_bins[1:]):
        e = summary[f"K{ks[-1]}"][f"snr_{lo:g}_{hi:g}"]
        lines.append(f"| {lo:g}-{hi:g} | {fmt(e['map'])} | {fmt(e['self'])} | "
                     f"{fmt(e['m_e_map'])} | {fmt(e['m_e_self'])} |")
    lines += ["", f"Cost per object: MAP fit {summary['t_fit_ms']:.1f} ms, self-calibration "
              f"with K = {args.realisations}: {summary['t_selfcal_ms']:.1f} ms "
              f"({summary['t_selfcal_ms'] / summary['t_fit_ms']:.1f}x the fit); spread of "
              f"the realisations over sqrt(E_VAR), median {summary['spread_over_sigma_median']:.2f}"]
    return "\n".join(lines)


def _consecutive(rows):
    """The rows sorted by galaxy and object, the galaxies renumbered 0, 1, ... (runs made
    with --first, or several runs together)."""
    rows = sorted(rows, key=lambda r: (r["galaxy"], r["object"]))
    index = {g: i for i, g in enumerate(sorted({r["galaxy"] for r in rows}))}
    return [dict(r, galaxy=index[r["galaxy"]]) for r in rows]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--galaxies", type=int, default=300)
    p.add_argument("--quick", action="store_true", help="24 galaxies, K = 8")
    p.add_argument("--snr", type=float, nargs=2, default=(10.0, 30.0))
    p.add_argument("--gmag", type=float, default=0.05)
    p.add_argument("--realisations", type=int, default=16)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--json", type=Path)
    p.add_argument("--at-truth", action="store_true",
                   help="diagnostic: self-calibrate the true model instead of the fit, so "
                        "that 'change' is minus the expected noise bias of the truth")
    p.add_argument("--reanalyse", type=Path, nargs="+", metavar="OBJECTS_JSON",
                   help="analyse previous runs' objects.json (several: their galaxies "
                        "together) instead of measuring")
    p.add_argument("--objects", type=Path, help="per-object table (default "
                   "build/bench-self-calibration/objects.json)")
    p.add_argument("--first", type=int, default=0,
                   help="index of the first galaxy (to extend an earlier run)")
    args = p.parse_args()
    if args.quick:
        args.galaxies, args.realisations = 24, 8
    ks = [k for k in (4, 8, 16, 32) if k <= args.realisations] or [args.realisations]
    if ks[-1] != args.realisations:
        ks.append(args.realisations)
    lo, hi = args.snr
    snr_bins = (lo, math.sqrt(lo * hi), hi)
    if args.reanalyse:
        rows = _consecutive([r for f in args.reanalyse for r in json.loads(f.read_text())])
        args.galaxies = len(rows) // 4
        args.realisations = len(rows[0]["samples"])
        ks = [k for k in ks if k <= args.realisations]
        summary = analyse(table(rows, ks), ks, snr_bins)
        print(markdown(summary, args, ks, snr_bins, math.nan))
        return
    psf = make_psf().image
    init = (psf, args.seed, args.gmag, tuple(args.snr), args.realisations, args.at_truth)
    t0 = time.perf_counter()
    rows = []
    if args.workers > 1:
        pool = multiprocessing.get_context("spawn").Pool(args.workers, init_worker, init)
        results = pool.imap(measure_galaxy, range(args.first, args.first + args.galaxies),
                            chunksize=2)
    else:
        init_worker(*init)
        results = map(measure_galaxy, range(args.first, args.first + args.galaxies))
    for k, r in enumerate(results):
        rows.extend(r)
        if (k + 1) % 10 == 0:
            log(f"{k + 1}/{args.galaxies} galaxies, {time.perf_counter() - t0:.0f} s")
    if args.workers > 1:
        pool.close()
        pool.join()
    wall = time.perf_counter() - t0
    BUILD.mkdir(parents=True, exist_ok=True)
    (args.objects or BUILD / "objects.json").write_text(json.dumps(rows))  # before analysing
    summary = analyse(table(_consecutive(rows), ks), ks, snr_bins)
    text = json.dumps({"args": {k: (list(v) if isinstance(v, tuple) else v)
                                for k, v in vars(args).items()
                                if k not in ("json", "objects", "reanalyse")},
                       "summary": summary, "wall_s": wall}, indent=1, default=str)
    (BUILD / "summary.json").write_text(text)
    if args.json:
        args.json.write_text(text)
    print(markdown(summary, args, ks, snr_bins, wall))


if __name__ == "__main__":
    main()
