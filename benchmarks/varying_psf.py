"""PSF leakage α and multiplicative bias m with a PSF that varies across the field, measured
with the truth PSF and with PSFEx- and PIFF-fitted models.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/varying_psf.py --output varpsf-run

Simulation (``lensmc.simulation``, ``psf.field_variation = "optical"``): ``--patches``
patches, each with its own shear (|g| = 0.04), of ``--galaxies`` bright galaxies
(20 < I_E < 21.5, r_e 0.1-0.5") and ``--stars`` stars (18.5-20) on a grid, 4 rotated clones,
``--exposures`` sub-pixel-dithered exposures of ``--exposure-scale`` x 565 s (S/N ~ 6e3
median; 2e4 with ``--exposure-scale 8000``: the pixel noise sets the error of α), the
Euclid-like obscured, strutted, broadband PSF with defocus, astigmatism and coma varying across the
detector (|ε_PSF| up to 0.05, 0.1 with ``--astigmatism-scale 2``) and an independent
wavefront offset per exposure.

PSF models, per patch and exposure (the clones share the optics, so the stars of clone 0
are fitted and the model serves every clone): Source Extractor detections matched to the
true stars; PSFEx (pixel basis, degree-2 polynomial); PIFF (pixel grid at half the pixel,
degree-2 polynomial). Their residuals against the truth grid in ε and size are taken at
every galaxy.

Measurement: MAP fits (``map_only``) of every galaxy on its clone's exposures, with the
truth PSF grids, the PSFEx files and the PIFF files, and with the fixed PSF at the
detector centre (what a single PSF image per exposure gives); ``--methods exact`` adds the
simulator's own field PSF, a callable (no grid interpolation, no position quantum). α, m
and c per component from
:func:`lensmc.calibration.object_psf_leakage`: each galaxy's residual ε̂ - ε_true averaged
over its 4 clones (which cancels the intrinsic shape and what is odd in it) regressed on
that galaxy's own PSF ε and its shear jointly; errors from the regression with the measured
scatter and from a bootstrap over galaxies; galaxies more than 5 robust standard deviations
off the fit are left out and counted (``n_clipped``; the unclipped fit and the old
4 x 4-cell estimator, :func:`lensmc.calibration.field_psf_leakage`, are reported too). The
PSF-model part of each fitted model's α and m is the same fit applied to ε̂_model -
ε̂_truth (the same objects and noise: only the PSF differs). ``--astigmatism-scale``
multiplies the field gradient of the astigmatism (the lever arm in ε_PSF); a larger
``--exposure-scale`` lowers the pixel noise, which sets the error of α. The catalogues are
written, and ``--reanalyse`` repeats only the analysis.

Writes ``results.json`` and the figure ``psf_leakage_field.png`` into ``--output``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # BLAS threads only fight on shared cores

import numpy as np  # noqa: E402

from lensmc import MeasureConfig  # noqa: E402
from lensmc.calibration import field_psf_leakage, object_psf_leakage  # noqa: E402
from lensmc.calibration.psf_fits import (detect_stars, fit_piff, fit_psfex,  # noqa: E402
                                         psf_residuals)
from lensmc.pipeline import load_exposure, load_psf, measure_catalogue  # noqa: E402
from lensmc.pipeline.psf_models import load_psf_model  # noqa: E402
from lensmc.plots import plot_psf_leakage_field  # noqa: E402
from lensmc.simulation import SimulationConfig, simulate_field  # noqa: E402


#: Sets more than CLIP robust standard deviations off the fit are left out (and counted).
CLIP = 5.0


def config_for(args) -> SimulationConfig:
    config = SimulationConfig()
    config.n_patches = args.patches
    config.layout.n_galaxies = args.galaxies
    config.layout.n_stars = args.stars
    config.population.galaxy_magnitudes = (20.0, 21.5)
    config.population.star_magnitudes = (18.5, 20.0)
    config.population.size_range = (0.1, 0.5)
    config.instrument.n_exposures = args.exposures
    config.instrument.dither = "subpixel"
    config.instrument.exposure_time = 565.0 * args.exposure_scale
    config.shear.n_clones = 4
    config.shear.magnitude = 0.04  # the leverage of m; far below where the response bends
    psf = config.psf
    psf.field_variation = "optical"
    a6, a5, a2 = psf.astigmatism
    psf.astigmatism = (a6, a5, a2 * args.astigmatism_scale)  # the lever arm of α
    psf.e1 = psf.e2 = 0.0  # the optics alone make the PSF's ellipticity
    psf.exposure_jitter = 0.01
    psf.n_wavelengths = args.wavelengths
    psf.field_nodes = args.nodes
    psf.grid_spacing = args.grid_spacing
    return config


def fit_models(sim, folder: Path, pixel_scale: float, methods):
    """{method: {(patch, exposure): path}} fitted to clone 0's stars, and the star counts."""
    truth = sim.truth
    models = {m: {} for m in methods}
    counts = {}
    for f in sim.exposures:
        if f.clone != 0:
            continue
        rows = (truth["PATCH_ID"] == f.patch) & (truth["CLONE_ID"] == 0) & truth["IS_STAR"]
        x = np.asarray(truth["X"][rows][:, f.exposure])
        y = np.asarray(truth["Y"][rows][:, f.exposure])
        work = folder / f"p{f.patch}_e{f.exposure}"
        catalogue = detect_stars(f.image, x, y, work)
        from astropy.io import fits

        with fits.open(catalogue) as hdus:
            found = hdus[2].data
            sx, sy = found["X_IMAGE"] - 1.0, found["Y_IMAGE"] - 1.0
        counts[(f.patch, f.exposure)] = len(sx)
        if "psfex" in models:
            models["psfex"][(f.patch, f.exposure)] = fit_psfex(catalogue, work)
        if "piff" in models:
            models["piff"][(f.patch, f.exposure)] = fit_piff(f.image, sx, sy, work, pixel_scale)
    return models, counts


def measure(sim, psf_of, measure_config, workers):
    """One catalogue of every galaxy, each clone measured on its own exposures."""
    truth = sim.truth
    rows = []
    for patch in range(sim.truth.meta["NPATCH"]):
        for clone in range(sim.truth.meta["NCLONE"]):
            files = [f for f in sim.exposures if f.patch == patch and f.clone == clone]
            exposures = [load_exposure(f.image) for f in files]
            psfs = [psf_of(f) for f in files]
            keep = (truth["PATCH_ID"] == patch) & (truth["CLONE_ID"] == clone) \
                & ~truth["IS_STAR"]
            table = measure_catalogue(exposures, psfs, truth["OBJECT_ID", "RA", "DEC"][keep],
                                      measure_config=measure_config, progress=False,
                                      workers=workers)
            rows.append(table)
    from astropy.table import vstack

    out = vstack(rows, metadata_conflicts="silent")
    index = {int(i): k for k, i in enumerate(out["OBJECT_ID"])}
    galaxies = truth[~truth["IS_STAR"]]
    order = np.array([index[int(i)] for i in galaxies["OBJECT_ID"]])
    return out[order], galaxies


def analyse(cat, galaxies, shape, reference=None, clip=CLIP):
    """α, m and c of one catalogue: the per-galaxy regression with the clones averaged
    (the estimator), the same without clipping, and the cells (for the figure)."""
    e = np.stack([cat["G1"], cat["G2"]], axis=1).astype(np.float64)
    e_true = np.stack([galaxies["E1_SHEARED"], galaxies["E2_SHEARED"]], axis=1)
    if reference is not None:  # the PSF-model part: the same fits on ε̂ - ε̂_truth
        e_true = np.stack([reference["G1"], reference["G2"]], axis=1).astype(np.float64)
    ok = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(e_true), axis=1) \
        & (np.asarray(cat["FIT_FLAGS"]) & 0xFFFF0000 == 0)
    if reference is not None:
        ok &= np.asarray(reference["FIT_FLAGS"]) & 0xFFFF0000 == 0
    w = ok.astype(np.float64)
    e, e_true = np.where(ok[:, None], e, 0.0), np.where(ok[:, None], e_true, 0.0)
    g = np.stack([galaxies["G1"], galaxies["G2"]], axis=1)
    e_psf = np.stack([galaxies["PSF_E1"], galaxies["PSF_E2"]], axis=1)
    x = np.asarray(galaxies["X"][:, 0])
    y = np.asarray(galaxies["Y"][:, 0])
    # A galaxy's clones share PATCH_ID and SOURCE_ID.
    groups = np.asarray(galaxies["PATCH_ID"], dtype=np.int64) * 1_000_000 \
        + np.asarray(galaxies["SOURCE_ID"], dtype=np.int64)
    leak = object_psf_leakage(e, e_true, e_psf, w, groups, g, bootstrap=1000, seed=1,
                              clip=clip)
    plain = object_psf_leakage(e, e_true, e_psf, w, groups, g, bootstrap=0)
    cell_leak, cells = field_psf_leakage(e, e_true, e_psf, w, x, y, shape, cells=4)
    residual = (e - e_true)[ok]
    out = {name: getattr(leak, name) for name in (
        "alpha1", "alpha1_err", "alpha1_err_bootstrap", "alpha2", "alpha2_err",
        "alpha2_err_bootstrap", "m1", "m1_err", "m2", "m2_err", "c1", "c1_err", "c2", "c2_err",
        "scatter1", "scatter2", "lever1", "lever2", "n_sets", "n_clipped")}
    out.update({"n": int(ok.sum()),
                "unclipped": {"alpha1": plain.alpha1, "alpha1_err": plain.alpha1_err,
                              "alpha2": plain.alpha2, "alpha2_err": plain.alpha2_err,
                              "m1": plain.m1, "m1_err": plain.m1_err, "m2": plain.m2,
                              "m2_err": plain.m2_err, "scatter1": plain.scatter1,
                              "scatter2": plain.scatter2, "n_sets": plain.n_sets},
                "cells": {"alpha1": cell_leak.alpha1, "alpha1_err": cell_leak.alpha1_err,
                          "alpha2": cell_leak.alpha2, "alpha2_err": cell_leak.alpha2_err},
                "residual_rms_per_object": [float(v) for v in residual.std(axis=0)],
                "residual_robust_per_object": [float(v) for v in _robust(residual)]})
    return out, cells


def _robust(values):
    """1.4826 x the median absolute deviation, per column."""
    return 1.4826 * np.median(np.abs(values - np.median(values, axis=0)), axis=0)


def reanalyse(output: Path, methods) -> None:
    """The analysis of the catalogues a previous run wrote into `output`."""
    from astropy.table import Table

    galaxies = Table.read(output / "galaxies.fits")
    shape = load_exposure(output / "sim" / "patch000_clone0_exp0.fits").image.shape
    catalogues = {m: Table.read(output / f"catalogue_{m}.fits") for m in methods
                  if (output / f"catalogue_{m}.fits").is_file()}
    results = {m: analyse(c, galaxies, shape)[0] for m, c in catalogues.items()}
    for m in ("psfex", "piff", "exact"):
        if m in catalogues and "truth" in catalogues:
            results[f"{m}-truth"] = analyse(catalogues[m], galaxies, shape,
                                            reference=catalogues["truth"])[0]
    for name, values in results.items():
        print(name, json.dumps(values), flush=True)
    (output / "results_reanalysed.json").write_text(json.dumps(results, indent=2) + "\n")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default="varpsf-run")
    parser.add_argument("--patches", type=int, default=4)
    parser.add_argument("--galaxies", type=int, default=24)
    parser.add_argument("--stars", type=int, default=40)
    parser.add_argument("--exposures", type=int, default=1)
    parser.add_argument("--exposure-scale", type=float, default=800.0)
    parser.add_argument("--wavelengths", type=int, default=7)
    parser.add_argument("--nodes", type=int, default=5)
    parser.add_argument("--grid-spacing", type=int, default=32)
    parser.add_argument("--astigmatism-scale", type=float, default=1.0,
                        help="multiplies the astigmatism's field gradient (2: |ε_PSF| to 0.1)")
    parser.add_argument("--reanalyse", action="store_true",
                        help="re-run only the analysis on the catalogues in --output")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--methods", nargs="*", default=["truth", "psfex", "piff", "fixed"])
    args = parser.parse_args()
    output = Path(args.output)
    if args.reanalyse:
        reanalyse(output, args.methods)
        return
    output.mkdir(parents=True, exist_ok=True)
    timings = {}
    start = time.perf_counter()
    config = config_for(args)
    sim = simulate_field(config, output / "sim", seed=args.seed, workers=2)
    timings["simulate"] = time.perf_counter() - start
    shape = load_exposure(sim.exposures[0].image).image.shape
    fitted = [m for m in ("psfex", "piff") if m in args.methods]
    start = time.perf_counter()
    models, counts = fit_models(sim, output / "psf", config.instrument.pixel_scale, fitted)
    timings["psf_fits"] = time.perf_counter() - start

    measure_config = MeasureConfig()
    measure_config.map_only = True
    measure_config.seed = args.seed
    truth_models = {}

    def truth_of(f):
        if f.psf not in truth_models:
            truth_models[f.psf] = load_psf_model(f.psf)
        return truth_models[f.psf]

    exact_fields = {}

    def exact_of(f):
        """The simulator's own field PSF (no grid interpolation, no position quantum)."""
        from lensmc.pipeline import PSFInput
        from lensmc.simulation.field import _psf_fields

        if f.patch not in exact_fields:  # each patch has its own detector shape
            own = load_exposure(f.image).image.shape
            exact_fields[f.patch] = _psf_fields(config, args.seed, f.patch, own, config.psf.e1,
                                                config.psf.e2, {})
        return PSFInput(function=exact_fields[f.patch][f.exposure].at,
                        oversampling=config.psf.oversampling)

    psf_of = {"truth": truth_of, "exact": exact_of,
              "fixed": lambda f: load_psf(sim.psfs[f.patch]),
              "psfex": lambda f: load_psf_model(models["psfex"][(f.patch, f.exposure)]),
              "piff": lambda f: load_psf_model(models["piff"][(f.patch, f.exposure)])}
    catalogues, results, cell_tables = {}, {}, {}
    for method in args.methods:
        start = time.perf_counter()
        catalogues[method], galaxies = measure(sim, psf_of[method], measure_config,
                                               args.workers)
        timings[f"measure_{method}"] = time.perf_counter() - start
        catalogues[method].write(output / f"catalogue_{method}.fits", overwrite=True)
        galaxies.write(output / "galaxies.fits", overwrite=True)
        results[method], cell_tables[method] = analyse(catalogues[method], galaxies, shape)
        print(method, json.dumps(results[method]), f"{timings[f'measure_{method}']:.0f} s",
              flush=True)
    for method in fitted + (["exact"] if "exact" in catalogues else []):
        if "truth" in catalogues:
            results[f"{method}-truth"], _ = analyse(catalogues[method], galaxies, shape,
                                                    reference=catalogues["truth"])
            print(f"{method} - truth", json.dumps(results[f"{method}-truth"]), flush=True)

    # PSF-model residuals at the galaxies of clone 0, in their first exposure: of the
    # finely sampled effective PSFs, and of the native-pixel point-source images that the
    # measurement sees (the figure's maps).
    residuals = {}
    first = galaxies[galaxies["CLONE_ID"] == 0]
    for method in fitted:
        for native in (False, True):
            de1, de2, ds, xs, ys = [], [], [], [], []
            for patch in range(args.patches):
                rows = first[first["PATCH_ID"] == patch]
                f = next(f for f in sim.exposures if f.patch == patch and f.clone == 0
                         and f.exposure == 0)
                model = psf_of[method](f)
                x, y = np.asarray(rows["X"][:, 0]), np.asarray(rows["Y"][:, 0])
                a, b, c = psf_residuals(model, truth_of(f), x, y, native=native)
                for store, values in ((de1, a), (de2, b), (ds, c), (xs, x), (ys, y)):
                    store.extend(float(v) for v in values)
            values = {"x": xs, "y": ys, "de1": de1, "de2": de2, "dsize": ds}
            summary = {k: [float(np.mean(values[k])), float(np.std(values[k]))]
                       for k in ("de1", "de2", "dsize")}
            key = f"{method}_residuals" + ("_native" if native else "")
            results[key] = summary
            if native:
                residuals[method] = values
            print(key, "mean, rms", json.dumps(summary), flush=True)
    per_object = {m: timings[f"measure_{m}"] / results[m]["n"] for m in args.methods}
    results["seconds_per_object"] = per_object
    results["timings"] = timings
    results["stars_matched"] = {f"{p}_{e}": n for (p, e), n in counts.items()}
    results["config"] = vars(args)
    results["uptime"] = open("/proc/loadavg").read().split()[:3]
    (output / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    plot_psf_leakage_field({m: cell_tables[m] for m in args.methods}, residuals, shape,
                           output / "psf_leakage_field.png")
    print(json.dumps({"seconds_per_object": per_object, "timings": timings}))


if __name__ == "__main__":
    main()
