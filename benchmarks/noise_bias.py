"""Noise-dependent measurement bias of bright matched-model galaxies, term by term.

Run with the repository's ``.venv`` interpreter (it re-executes itself with it if needed)::

    .venv/bin/python benchmarks/noise_bias.py --quick              # 40 galaxies, ~1 min
    .venv/bin/python benchmarks/noise_bias.py --galaxies 600       # MAP, both noise levels
    .venv/bin/python benchmarks/noise_bias.py --galaxies 300 --mcmc

A benchmark, not a test. Target (issue "Every catalogue row honest", deliverable 5): on a
bright matched-model set at the simulator's nominal noise (SNR 70-1400, |g| = 0.05), the
measurement bias |m| < 1e-3 with sigma_m <= 7e-4; the same galaxies with 50x less noise
|m| < 3e-4.

Simulation (galaxies drawn with the model the fit uses)

* PSF, renderer, stamp: as ``accuracy_run.py`` (diffraction PSF with isophote ellipticity
  (0.04, -0.02), ``GalaxyRenderer``, 64 x 64 px at 0.1"/px). r_e log-uniform 0.15-0.6",
  B/T uniform 0-0.5, intrinsic e1, e2 ~ N(0, 0.25) (|e| < 0.8), a sub-pixel offset.
* Each galaxy gives 4 objects: the intrinsic ellipticity and its 90-degree rotation, each
  under +g and -g (|g| = --gmag, random angle). All four share ONE standard-normal field z
  and one offset, so the noise cancels to first order in the +g/-g difference (sigma_m is
  small with few galaxies) and the rotated pair cancels the intrinsic shape.
* Pixels follow the simulator's noise model (``lensmc.simulation.noise``) with the default
  ``InstrumentConfig``: electrons = bias + (sky + dark) tau + source
  + s sqrt(sigma_bg^2 + source) z, digitised to integer ADU with gain s G, where
  sigma_bg^2 = (sky + dark) tau + read^2 (so rounding adds s^2 G^2 / 12) and s = 1 at
  nominal noise or 1/50 (--low-noise-factor) "50x less noise": every noise term, the
  objects' own Poisson noise and digitisation included, scales by s. The flux is set from
  the nominal SNR = flux sqrt(sum p^2) / sigma_total (log-uniform in 70-1400), the same
  galaxy at both noise levels.
* Detection segment: SEP ``extract`` on the background-subtracted stamp with the
  pipeline's DetectionConfig defaults (1.5 sigma, conv filter, min area 5), sigma known.

Measurement of every object, each a different source of the data and weights passed to
``measure_group`` (default MeasureConfig, ``map_only`` unless --mcmc):

* ``engine``: exact background subtracted, uniform weight 1/sigma_total^2 (sky-only, like
  the simulator's weight maps).
* ``pipeline``: the stamp cut by ``lensmc.pipeline.stamps.cut_stamp`` from the ADU image
  with the segment: the pipeline's own local background and noise estimates.
* ``pipeline_true_background``: the pipeline's noise estimate, the exact background.
* ``pipeline_true_noise``: the pipeline's background estimate, the exact sigma.
* ``noiseless`` (one run, s = 0): the engine on the noiseless pixels.

Analysis: for each galaxy the twin difference D = (e(+g, 0) + e(+g, 90) - e(-g, 0)
- e(-g, 90)) / 4 = (1 + m) g + noise; m_i = sum D_i g_i / sum g_i^2 - 1 per component,
with errors from the scatter of D about the fit (galaxies are independent), and m in bins
of nominal SNR. Also the mean background error (estimated - true, in sigma) and noise
ratio (estimated / true sigma) of the pipeline stamps.

Output: markdown on stdout, progress on stderr, per-object table and summary in
``build/bench-noise-bias/`` (``--json FILE`` for the summary).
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
BUILD = ROOT / "build" / "bench-noise-bias"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
os.environ.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
if (VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve()
        and __name__ == "__main__"):
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), __file__, *sys.argv[1:]])

import numpy as np  # noqa: E402

CANVAS = 128  # simulated image side; the pipeline chooses the stamp inside it
PIXEL_SCALE = 0.1
OVERSAMPLING = 3
PSF_GRID = 191
PSF_E = (0.04, -0.02)
JACOBIAN = ((PIXEL_SCALE, 0.0), (0.0, PIXEL_SCALE))
SNR_RANGE = (70.0, 1400.0)
MIN_STAMP, SIZE_FACTOR = 64, 18.0  # PipelineConfig's defaults
RE_RANGE = (0.15, 0.6)
BT_RANGE = (0.0, 0.5)
E_SIGMA, E_LIMIT = 0.25, 0.8
SNR_BINS = (70.0, 140.0, 280.0, 560.0, 1400.0)
VARIANTS = ("engine", "pipeline", "pipeline_true_background", "pipeline_true_noise",
            "pipeline_refit")
# (rotation in units of 90 degrees, shear sign) of the 4 objects of a galaxy
OBJECTS = ((0, 1.0), (1, 1.0), (0, -1.0), (1, -1.0))

_W = {}


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def make_psf():
    from lensmc.simulation import PSFConfig, diffraction_psf

    config = PSFConfig()
    config.size = PSF_GRID
    config.oversampling = OVERSAMPLING
    return diffraction_psf(config, PSF_E[0], PSF_E[1], PIXEL_SCALE)


def init_worker(psf_image, seed, gmag, scales, mcmc, variants=VARIANTS, candidate=False):
    import lensmc
    from lensmc.simulation import InstrumentConfig

    bank = lensmc.TemplateBank()
    from lensmc.pipeline.inputs import PSFInput

    convolvers = {n: lensmc.PSFConvolver(psf_image, n, oversampling=OVERSAMPLING)
                  for n in (64, 96, 128)}
    config = lensmc.MeasureConfig()
    config.seed = seed
    config.map_only = not mcmc
    if candidate:  # the candidate default: SLSQP and the Laplace-importance sampler
        config.optimiser.gradient_algorithm = lensmc._core.GradientAlgorithm.slsqp
        config.sampler.kind = lensmc._core.SamplerKind.laplace_importance
    from astropy.wcs import WCS

    wcs = WCS(naxis=2)
    wcs.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    wcs.wcs.crval = [150.0, 2.0]
    wcs.wcs.crpix = [CANVAS / 2 + 1, CANVAS / 2 + 1]
    wcs.wcs.cd = np.diag([-PIXEL_SCALE, PIXEL_SCALE]) / 3600.0
    _W.update(variants=tuple(variants), wcs=wcs, lensmc=lensmc, bank=bank, convolvers=convolvers, config=config,
              seed=seed, gmag=gmag, scales=scales, instrument=InstrumentConfig(),
              psf=PSFInput(image=psf_image, oversampling=OVERSAMPLING),
              renderer=lensmc.GalaxyRenderer(bank, convolvers[CANVAS], jacobian=JACOBIAN))


def draw_galaxy(seed, k, gmag):
    rng = np.random.default_rng([seed, 0, k])
    re = math.exp(rng.uniform(*np.log(RE_RANGE)))
    bt = rng.uniform(*BT_RANGE)
    snr = math.exp(rng.uniform(*np.log(SNR_RANGE)))
    while True:
        e_int = complex(*rng.normal(0.0, E_SIGMA, 2))
        if abs(e_int) < E_LIMIT:
            break
    g = gmag * np.exp(2j * rng.uniform(0.0, math.pi))
    dx, dy = rng.uniform(-0.5, 0.5, 2)
    return re, bt, snr, e_int, complex(g), dx, dy


def segment(data, sigma):
    """The detection segment of the central object (SEP, the pipeline's defaults)."""
    import sep

    from lensmc.pipeline.detection import DetectionConfig

    d = DetectionConfig()
    kernel = np.array([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]])
    try:
        _, seg = sep.extract(np.ascontiguousarray(data, dtype=np.float64), d.threshold,
                             err=sigma, minarea=d.min_area, filter_kernel=kernel,
                             filter_type=d.filter_type, deblend_nthresh=d.deblend_nthresh,
                             deblend_cont=d.deblend_cont, clean=d.clean,
                             clean_param=d.clean_param, segmentation_map=True)
    except Exception:  # no segment: every pixel is background
        return np.zeros(data.shape, dtype=np.int64)
    centre = seg[CANVAS // 2, CANVAS // 2]
    # Keep only the central object's segment: others (noise peaks) would be masked.
    return np.where(seg == centre, 1, 0).astype(np.int64) if centre else \
        np.zeros(data.shape, dtype=np.int64)


def measure(data, weight, position, oid, refit=None):
    """(e1, e2, flags) of one object; with `refit` (the StampData whose data these are),
    refitted as the pipeline does with ``PipelineConfig.background_refit``."""
    from lensmc.pipeline.background_refit import model_background, restore_background

    lensmc = _W["lensmc"]

    def exposure(d):
        return lensmc.Exposure(np.ascontiguousarray(d), np.ascontiguousarray(weight),
                               _W["convolvers"][data.shape[0]], JACOBIAN, [position])

    r = lensmc.measure_group([exposure(data)], [oid], _W["bank"], _W["config"])
    if refit is not None:
        (level,) = model_background([exposure(data)], [refit.background_pixels],
                                    [refit.noise], r, _W["bank"], _W["config"].prior) or [0.0]
        if level:
            r = lensmc.measure_group([exposure(restore_background(data, weight, level))],
                                     [oid], _W["bank"], _W["config"])
    r = r[0]
    return float(r["e1"]), float(r["e2"]), int(r["flags"])


def measure_galaxy(k):
    """The 4 objects of galaxy k at every noise scale; a list of row dicts."""
    from lensmc.pipeline.inputs import ExposureInput
    from lensmc.pipeline.stamp_sizing import choose_stamp
    from lensmc.pipeline.stamps import cut_stamp
    from lensmc.simulation import rotate_ellipticity, shear_ellipticity, sheared_size
    from lensmc.simulation.noise import background_electrons

    w, inst = _W, _W["instrument"]
    re, bt, snr, e_int, g0, dx, dy = draw_galaxy(w["seed"], k, w["gmag"])
    z = np.random.default_rng([w["seed"], 1, k]).standard_normal((CANVAS, CANVAS))
    sky = background_electrons(inst)
    sigma_e2 = sky + inst.read_noise ** 2  # electrons^2, before digitisation
    centre = CANVAS // 2
    rows, flux = [], None
    for j, (rot, sign) in enumerate(OBJECTS):
        g = sign * g0
        e_c = complex(rotate_ellipticity(e_int, rot, 2))
        e_true = complex(shear_ellipticity(e_c, g))
        disc, bulge = w["renderer"].render(e1=e_true.real, e2=e_true.imag,
                                           re=float(sheared_size(re, e_c, e_true)),
                                           du=dx * PIXEL_SCALE, dv=dy * PIXEL_SCALE)
        unit = (1.0 - bt) * disc + bt * bulge
        if flux is None:  # the first object fixes the galaxy's flux from the nominal SNR
            sigma_total = math.sqrt(sigma_e2 + inst.gain ** 2 / 12.0)
            flux = snr * sigma_total / math.sqrt(float(np.sum(unit ** 2)))
        source = flux * unit
        oid = 4 * k + j
        row = {"galaxy": k, "object": j, "rot": rot, "sign": sign, "g1": g.real,
               "g2": g.imag, "e1_true": e_true.real, "e2_true": e_true.imag, "re": re,
               "bt": bt, "snr": snr}
        for s in w["scales"]:
            tag = f"s{s:g}"
            if s == 0:
                n = row.get("s1_stamp", 64)  # the stamp of the nominal-noise run
                lo = centre - n // 2
                cut = source[lo:lo + n, lo:lo + n]
                row[f"{tag}_engine_e1"], row[f"{tag}_engine_e2"], _ = measure(
                    cut, np.ones_like(cut), (n // 2 + dx, n // 2 + dy), oid)
                continue
            gain = inst.gain * s
            sigma = s * math.sqrt(sigma_e2 + inst.gain ** 2 / 12.0)  # e- per pixel
            electrons = (inst.bias + sky + source
                         + s * np.sqrt(sigma_e2 + np.maximum(source, 0.0)) * z)
            adu = np.rint(electrons / gain)
            true_data = adu * gain - inst.bias - sky
            true_weight = np.full_like(true_data, 1.0 / sigma ** 2)
            seg = segment(true_data, sigma)
            exposure = ExposureInput(image=adu, wcs=w["wcs"], zero_point=inst.zero_point,
                                     gain=gain, exposure_time=1.0, bias=inst.bias / gain,
                                     segmentation=seg)
            n = choose_stamp(exposure, w["psf"], centre, centre, 0.0, {1}, [math.nan],
                             MIN_STAMP, SIZE_FACTOR)
            stamp = cut_stamp(exposure, centre, centre, n, {1}, gain)
            x0, y0 = stamp.origin
            true_data = true_data[y0:y0 + n, x0:x0 + n]
            true_weight = true_weight[y0:y0 + n, x0:x0 + n]
            position = (centre + dx - x0, centre + dy - y0)
            sources = {"engine": (true_data, true_weight),
                       "pipeline": (stamp.data, stamp.weight),
                       "pipeline_true_background": (true_data, stamp.weight),
                       "pipeline_true_noise": (stamp.data, true_weight),
                       "pipeline_refit": (stamp.data, stamp.weight)}
            for name in w["variants"]:
                data, weight = sources[name]
                e1, e2, flags = measure(data, weight, position, oid,
                                        stamp if name == "pipeline_refit" else None)
                row[f"{tag}_{name}_e1"], row[f"{tag}_{name}_e2"] = e1, e2
                row[f"{tag}_{name}_flags"] = flags
            row[f"{tag}_background_error"] = (stamp.background - sky) / sigma
            row[f"{tag}_noise_ratio"] = stamp.noise / sigma
            row[f"{tag}_segment_pixels"] = int(seg.sum())
            row[f"{tag}_stamp"] = n
        rows.append(row)
    return rows


def run(args, psf_image):
    init = (psf_image, args.seed, args.gmag, args.scales, args.mcmc, args.variants,
            args.candidate)
    t0 = time.perf_counter()
    rows = []
    if args.workers <= 1:
        init_worker(*init)
        results = map(measure_galaxy, range(args.galaxies))
    else:
        pool = multiprocessing.get_context("spawn").Pool(args.workers, init_worker, init)
        results = pool.imap(measure_galaxy, range(args.galaxies), chunksize=4)
    for k, r in enumerate(results):
        rows.extend(r)
        if (k + 1) % max(1, args.galaxies // 10) == 0:
            log(f"  {k + 1}/{args.galaxies} galaxies, {time.perf_counter() - t0:.0f} s")
    if args.workers > 1:
        pool.close()
        pool.join()
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}, \
        time.perf_counter() - t0


def twin_bias(t, key, select=None, reference=None):
    """m1, m2 (and errors) from the per-galaxy twin differences of column prefix `key`;
    with `reference` (another prefix), of the difference key - reference on the same
    pixels, whose error is much smaller than either's."""
    n = t["galaxy"].max() + 1
    sel = np.ones(n, dtype=bool) if select is None else select
    out = {}
    for i, comp in ((1, "e1"), (2, "e2")):
        # The measurement error e - e_true: the truth's own non-linear response to g is
        # the same for every variant and is not a measurement bias.
        base = t[f"{comp}_true"] if reference is None else t[f"{reference}_{comp}"]
        e = (t[f"{key}_{comp}"] - base).reshape(n, 4)
        g = t[f"g{i}"].reshape(n, 4)[:, 0]
        d = (e[:, 0] + e[:, 1] - e[:, 2] - e[:, 3]) / 4.0
        d, g = d[sel], g[sel]
        if len(g) < 2:
            out[f"m{i}"] = out[f"m{i}_err"] = math.nan
            continue
        slope = float(np.sum(d * g) / np.sum(g * g))
        r = d - slope * g
        out[f"m{i}"] = slope
        out[f"m{i}_err"] = float(math.sqrt(np.sum(g * g * r * r)) / np.sum(g * g))
    if np.isfinite(out["m1_err"]) and out["m1_err"] > 0 and out["m2_err"] > 0:
        w1, w2 = 1 / out["m1_err"] ** 2, 1 / out["m2_err"] ** 2
        out["m"] = (w1 * out["m1"] + w2 * out["m2"]) / (w1 + w2)
        out["m_err"] = 1 / math.sqrt(w1 + w2)
    else:
        out["m"] = out["m_err"] = math.nan
    out["galaxies"] = int(sel.sum())
    return out


def analyse(t, scales, variants):
    n = t["galaxy"].max() + 1
    snr = t["snr"].reshape(n, 4)[:, 0]
    summary = {}
    for s in scales:
        tag = f"s{s:g}"
        names = ("engine",) if s == 0 else variants
        for name in names:
            key = f"{tag}_{name}"
            entry = {"all": twin_bias(t, key)}
            for lo, hi in zip(SNR_BINS[:-1], SNR_BINS[1:]):
                entry[f"snr {lo:g}-{hi:g}"] = twin_bias(t, key, (snr >= lo) & (snr < hi))
            if s != 0:
                flags = t[f"{key}_flags"]
                entry["flagged"] = int(np.count_nonzero(flags))
            if name != "engine" and f"{tag}_engine_e1" in t:
                entry["minus engine"] = twin_bias(t, key, reference=f"{tag}_engine")
            summary[key] = entry
        if s != 0:
            for q in ("background_error", "noise_ratio", "segment_pixels"):
                v = t[f"{tag}_{q}"]
                summary[f"{tag}_{q}"] = {"mean": float(np.mean(v)),
                                         "err": float(np.std(v) / math.sqrt(v.size / 4))}
    return summary


def fmt(b, key, scale=1e3):
    return f"{b[key] * scale:+.2f} ± {b[key + '_err'] * scale:.2f}"


def markdown(summary, scales, args, wall):
    variants = args.variants
    lines = [f"{args.galaxies} galaxies × 4 objects, |g| = {args.gmag}, seed {args.seed}, "
             f"{'MCMC' if args.mcmc else 'MAP'}, {wall:.0f} s wall, load "
             f"{os.getloadavg()[0]:.1f}", "",
             "m in 1e-3 (twin differences; error from the galaxies' scatter):", "",
             "| noise | data and weights | m1 | m2 | m | flagged |", "|---|---|---|---|---|---|"]
    for s in scales:
        tag = f"s{s:g}"
        for name in (("engine",) if s == 0 else variants):
            e = summary[f"{tag}_{name}"]
            a = e["all"]
            lines.append(f"| {'none' if s == 0 else f'×{s:g}'} | {name} | {fmt(a, 'm1')} | "
                         f"{fmt(a, 'm2')} | {fmt(a, 'm')} | {e.get('flagged', '-')} |")
    lines += ["", "Δm = variant − engine on the same pixels, 1e-3:", "",
              "| noise | data and weights | Δm1 | Δm2 | Δm |", "|---|---|---|---|---|"]
    for s in scales:
        for name in variants if s != 0 else ():
            d = summary[f"s{s:g}_{name}"].get("minus engine")
            if d is not None:
                lines.append(f"| ×{s:g} | {name} | {fmt(d, 'm1')} | {fmt(d, 'm2')} | "
                             f"{fmt(d, 'm')} |")
    lines += ["", "m (both components) in bins of nominal SNR, 1e-3:", "",
              "| noise | data and weights | " + " | ".join(
                  f"{lo:g}-{hi:g}" for lo, hi in zip(SNR_BINS[:-1], SNR_BINS[1:])) + " |",
              "|---|---|" + "---|" * (len(SNR_BINS) - 1)]
    for s in scales:
        tag = f"s{s:g}"
        for name in (("engine",) if s == 0 else variants):
            e = summary[f"{tag}_{name}"]
            cells = [fmt(e[f"snr {lo:g}-{hi:g}"], "m")
                     for lo, hi in zip(SNR_BINS[:-1], SNR_BINS[1:])]
            lines.append(f"| {'none' if s == 0 else f'×{s:g}'} | {name} | "
                         + " | ".join(cells) + " |")
    lines += ["", "| noise | background error (σ) | noise estimate / σ | segment pixels |",
              "|---|---|---|---|"]
    for s in scales:
        if s == 0:
            continue
        tag = f"s{s:g}"
        b, r, p = (summary[f"{tag}_{q}"] for q in
                   ("background_error", "noise_ratio", "segment_pixels"))
        lines.append(f"| ×{s:g} | {b['mean']:+.4f} ± {b['err']:.4f} | "
                     f"{r['mean']:.4f} ± {r['err']:.4f} | {p['mean']:.0f} |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--galaxies", type=int, default=400)
    parser.add_argument("--quick", action="store_true", help="40 galaxies")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--gmag", type=float, default=0.05)
    parser.add_argument("--low-noise-factor", type=float, default=50.0)
    parser.add_argument("--no-low-noise", action="store_true")
    parser.add_argument("--noiseless", action="store_true", help="add a noiseless run")
    parser.add_argument("--mcmc", action="store_true", help="posterior mean instead of MAP")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--candidate", action="store_true",
                        help="SLSQP optimiser and the laplace_importance sampler")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--json", type=Path)
    parser.add_argument("--analyse", type=Path, metavar="NPZ",
                        help="re-analyse a saved per-object table (same options)")
    args = parser.parse_args()
    if args.quick:
        args.galaxies = 40
    args.scales = [1.0] + ([] if args.no_low_noise else [1.0 / args.low_noise_factor]) \
        + ([0.0] if args.noiseless else [])
    if args.analyse:
        t = dict(np.load(args.analyse))
        print(markdown(analyse(t, args.scales, args.variants), args.scales, args, math.nan))
        return
    t, wall = run(args, make_psf().image)
    summary = analyse(t, args.scales, args.variants)
    print(markdown(summary, args.scales, args, wall))
    BUILD.mkdir(parents=True, exist_ok=True)
    name = (f"noise_bias_n{args.galaxies}_seed{args.seed}_{'mcmc' if args.mcmc else 'map'}"
            + ("_candidate" if args.candidate else ""))
    np.savez(BUILD / f"{name}.npz", **t)
    out = args.json or BUILD / f"{name}.json"
    out.write_text(json.dumps({"args": {k: v for k, v in vars(args).items()
                                        if k != "json"}, "wall": wall,
                               "summary": summary}, indent=1, default=str))
    log(f"wrote {out}")


if __name__ == "__main__":
    main()
