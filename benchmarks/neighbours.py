"""Neighbours against isolated objects: shape errors per class on random fields with pairs.

Run with the repository's ``.venv`` interpreter::

    .venv/bin/python benchmarks/neighbours.py --quick            # ~1 min: one small field
    .venv/bin/python benchmarks/neighbours.py                    # 3 fields (see --fields)
    .venv/bin/python benchmarks/neighbours.py --routes fof1,footprint --mcmc
    .venv/bin/python benchmarks/neighbours.py --galaxies 200 --fields 5 --exposures 4 \
        --routes fof1 --keep build/nb/sims --objects build/nb/fof1.fits

``--keep DIR`` keeps each field's simulation in DIR/field<N> and measures a field kept
there again without simulating it (the same pixels for a before/after comparison);
``--objects FILE`` writes every detection's row with its matched truth (TRUE_*), class and
nearest-detection distance, to look at the outliers one by one.

A benchmark, not a test (issue "Every catalogue row honest", deliverable 4). Targets:
rms(e - e_true) of singletons with a neighbour within 3" at most 1.3x that of isolated
objects, friend-of-friend members at most 1.5x, fewer than 0.5 % of objects off by > 0.3.

Simulation: ``lensmc.simulation.simulate_field``, random layout at 30 galaxies/arcmin^2
(``--galaxies`` per field, default 400, so about 13 arcmin^2), the default population
(20 < m < 24.5, power-law counts, log-normal sizes about 0.3" at m = 22, B/T ~ Beta(1, 3))
and stars (6 /arcmin^2, point sources), with ``layout.pair_fraction = 0.25``: a quarter of
the galaxies is moved to 0.5-2.5" from a partner galaxy. One clone, shear |g| = 0.02,
``--exposures`` (default 1) exposures with the simulator's noise, the built-in diffraction
PSF, our renderer (``--galsim`` draws with GalSim instead). Each field has its own seed.

Measurement: SEP detection on the exposures (``detect_and_segment``, default settings),
then ``measure_catalogue`` in MAP mode (``--mcmc``: the default MCMC) on one process, once
per route (``--routes``):

* ``fof1``: the old behaviour: friend-of-friend groups at r_friend = 1", other objects
  masked by their SEP segments dilated by one pixel.
* ``fof3``: friend-of-friend at 3".
* ``footprint``: groups by overlap of light footprints (``PipelineConfig.grouping =
  "footprint"``; :func:`lensmc.pipeline.grouping.footprint_groups`).
* ``mask``: r_friend = 1", and the footprints of the objects outside the group masked
  as well as their segments (``PipelineConfig.mask_footprints``): a mask that grows with
  the neighbour's brightness and size.
* ``footprint+mask``: both.
* ``NAME@T``: route NAME with ``PipelineConfig.footprint_threshold = T``.

Matching and classes: measured rows are matched to the truth within 0.3"
(``lensmc.calibration.matching``); stars, unmatched rows and rows without finite
estimates are left out (their numbers are reported). Classes, from the detections (what a
user sees): *FoF members*: in a 1" friend-of-friend group of two or more detections;
*singleton with neighbour*: alone at 1" but another detection within 3"; *isolated*: no
other detection within 3". The classes do not depend on the route, so every route is
compared on the same objects.

Reported per route and class: N, rms(e - e_true) over both components (sqrt of the mean
of (de1^2 + de2^2)/2) with its bootstrap error (400 resamplings of the objects), its ratio
to the isolated class (error from the same bootstrap), the fraction with |e - e_true| > 0.3
(complex modulus) with its binomial error, the count of such outliers expected from the
rows' own E_VAR, the same among the rows with SHEAR_WEIGHT > 0 (and the rms and ratios of
those rows in a second table), flagged rows, and the cost: CPU seconds
(``process_time``) per measured object of the whole ``measure_catalogue`` call and its
wall time, with the machine's load average before and after. Markdown on stdout; the
summary JSON to ``build/bench-neighbours/neighbours_<...>.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"

if Path(sys.prefix).resolve() != (ROOT / ".venv").resolve() and VENV_PYTHON.exists() \
        and os.environ.get("LENSMC_BENCH_REEXEC") != "1":
    os.environ["LENSMC_BENCH_REEXEC"] = "1"
    os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), *sys.argv])

from scipy.spatial import cKDTree  # noqa: E402

from lensmc import MeasureConfig, TemplateBank  # noqa: E402
from lensmc.calibration.matching import match_catalogues  # noqa: E402
from lensmc.pipeline import PipelineConfig, load_exposure, load_psf  # noqa: E402
from lensmc.pipeline import measure_catalogue  # noqa: E402
from lensmc.pipeline.detection import detect_and_segment  # noqa: E402
from lensmc.pipeline.grouping import friends_of_friends  # noqa: E402
from lensmc.simulation import SimulationConfig, simulate_field  # noqa: E402

ARCSEC = 1.0 / 3600.0
CLASSES = ("isolated", "singleton_neighbour", "fof_member")
#: The routes: PipelineConfig settings on top of the defaults.
ROUTES = {
    "fof1": {"r_friend": 1.0},
    "fof3": {"r_friend": 3.0},
    "footprint": {"grouping": "footprint"},
    "mask": {"mask_footprints": True},
    "footprint+mask": {"grouping": "footprint", "mask_footprints": True},
}
OFF_LIMIT = 0.3
NEIGHBOUR_RADIUS = 3.0
BOOTSTRAP = 400


def route_settings(route):
    """PipelineConfig settings of a route name: ROUTES[name], and "name@T" sets the
    footprint threshold T (in noise units)."""
    name, _, threshold = route.partition("@")
    settings = dict(ROUTES[name])
    if threshold:
        settings["footprint_threshold"] = float(threshold)
    return settings


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def load():
    return [round(v, 2) for v in os.getloadavg()]


def simulation_config(args):
    config = SimulationConfig()
    config.layout.kind = "random"
    config.layout.n_galaxies = args.galaxies
    config.layout.galaxy_density = 30.0
    config.layout.pair_fraction = 0.25
    config.instrument.n_exposures = args.exposures
    config.instrument.dither = "subpixel" if args.exposures > 1 else "none"
    config.shear.n_clones = 1
    if args.galsim:
        config.galaxy_model.renderer = "galsim"
    return config


def classes(ra, dec):
    """Class index (into CLASSES) of every detection, from the detections alone."""
    labels = friends_of_friends(ra, dec, 1.0)
    size = np.bincount(labels)[labels]
    dec0 = np.radians(np.mean(dec))
    xy = np.column_stack([ra * np.cos(dec0), dec]) / ARCSEC
    distance, _ = cKDTree(xy).query(xy, k=2)
    nearest = distance[:, 1] if len(xy) > 1 else np.full(len(xy), np.inf)
    out = np.where(size > 1, 2, np.where(nearest <= NEIGHBOUR_RADIUS, 1, 0))
    return out, nearest


def simulate_and_detect(args, field, directory):
    """One field: (exposures with segmentation, psfs, detection catalogue, truth)."""
    seed = args.seed + field
    kept = Path(directory) / "truth.fits"
    if args.keep is not None and kept.exists():
        # A kept simulation is measured again as it is (same files, same detections).
        from astropy.table import Table
        images = sorted(Path(directory).glob("patch000_clone0_exp*[0-9].fits"))
        exposures = [load_exposure(str(f)) for f in images]
        psfs = [load_psf(str(Path(directory) / "patch000_psf.fits")) for _ in images]
        truth = Table.read(kept)
        if len(images) != args.exposures:
            raise SystemExit(f"{directory}: {len(images)} exposures kept, not {args.exposures}")
    else:
        sim = simulate_field(simulation_config(args), directory, seed=seed, workers=1)
        exposures = [load_exposure(f.image) for f in sim.exposures]
        psfs = [load_psf(f.psf) for f in sim.exposures]
        truth = sim.truth
    catalogue, exposures = detect_and_segment(exposures)
    return exposures, psfs, catalogue, truth


def measure(exposures, psfs, catalogue, route, mcmc, bank):
    fit = MeasureConfig()
    fit.map_only = not mcmc
    config = PipelineConfig(**route_settings(route))
    before = load()
    cpu, wall = time.process_time(), time.perf_counter()
    table = measure_catalogue(exposures, psfs, catalogue, measure_config=fit, config=config,
                              bank=bank, progress=False)
    cost = {"cpu_seconds": time.process_time() - cpu,
            "wall_seconds": time.perf_counter() - wall, "load_before": before,
            "load_after": load(), "objects": len(table)}
    return table, cost


def errors_of(table, catalogue, truth):
    """Per detection: (de1, de2, matched galaxy with finite estimates, flags)."""
    match = match_catalogues(catalogue["RA"], catalogue["DEC"], truth["RA"], truth["DEC"])
    index = match.index
    matched = index >= 0
    t = np.where(matched, index, 0)
    galaxy = matched & ~np.asarray(truth["IS_STAR"])[t]
    g1, g2 = np.asarray(table["G1"], float), np.asarray(table["G2"], float)
    ok = galaxy & np.isfinite(g1) & np.isfinite(g2)
    de1 = g1 - np.asarray(truth["E1_SHEARED"])[t]
    de2 = g2 - np.asarray(truth["E2_SHEARED"])[t]
    return (de1, de2, ok, galaxy, np.asarray(table["FIT_FLAGS"], np.int64),
            np.asarray(table["E_VAR"], float), np.asarray(table["SHEAR_WEIGHT"], float))


def field_directory(keep, field):
    """A temporary directory, or KEEP/field<N> when the simulations are kept."""
    if keep is None:
        return tempfile.TemporaryDirectory()
    path = keep / f"field{field}"
    path.mkdir(parents=True, exist_ok=True)
    return contextlib.nullcontext(str(path))


#: Row columns copied to the per-object table (those present in the catalogue).
OBJECT_COLUMNS = ("OBJECT_ID", "GROUP_ID", "GROUP_SIZE", "G1", "G2", "E_VAR", "FLUX",
                  "SNR", "RE", "BULGE_FRAC", "FIT_FLAGS", "SHEAR_WEIGHT", "CHI2", "DOF",
                  "COVERAGE_FLUX", "UNMASKED_FRACTION", "STAMP_SIZE", "DELTA_RA",
                  "DELTA_DEC")
#: Truth columns copied (those present).
TRUTH_COLUMNS = ("OBJECT_ID", "E1_SHEARED", "E2_SHEARED", "MAG", "FLUX", "RE", "BULGE_FRAC",
                 "IS_STAR")


def object_rows(table, catalogue, truth, klass, field, route):
    """Every detection's row, its matched truth (TRUE_*), class and nearest detection."""
    from astropy.table import Table
    _, nearest = classes(np.asarray(catalogue["RA"]), np.asarray(catalogue["DEC"]))
    match = match_catalogues(catalogue["RA"], catalogue["DEC"], truth["RA"], truth["DEC"])
    index = np.asarray(match.index)
    t = np.where(index >= 0, index, 0)
    out = Table()
    out["FIELD"] = np.full(len(catalogue), field)
    out["ROUTE"] = np.full(len(catalogue), route)
    out["DETECTION"] = np.arange(len(catalogue))
    out["RA"] = np.asarray(catalogue["RA"])
    out["DEC"] = np.asarray(catalogue["DEC"])
    out["CLASS"] = klass
    out["NEAREST"] = nearest
    out["TRUTH_INDEX"] = index
    for name in OBJECT_COLUMNS:
        if name in table.colnames and np.ndim(table[name][0]) == 0:
            out[name] = np.asarray(table[name])
    for name in TRUTH_COLUMNS:
        if name in truth.colnames:
            out["TRUE_" + name] = np.where(index >= 0, np.asarray(truth[name])[t],
                                           np.zeros(1, np.asarray(truth[name]).dtype))
    return out


def rms(de1, de2):
    return float(np.sqrt(np.mean(0.5 * (de1**2 + de2**2)))) if len(de1) else float("nan")


def weighted_outliers(de1, de2, e_var, weight):
    """Outliers among the rows with a shear weight, and the count expected from E_VAR.

    A row whose error is legitimately large is not a misfit: with per-component variance
    C_e, a Gaussian error exceeds OFF_LIMIT in modulus with probability
    exp(-OFF_LIMIT^2 / (2 C_e)); the sum over the rows is the expected count (rows with a
    non-finite E_VAR count as certain outliers, so the expectation is an upper bound).
    """
    off = np.hypot(de1, de2) > OFF_LIMIT
    weighted = weight > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(np.isfinite(e_var) & (e_var > 0),
                     np.exp(-OFF_LIMIT**2 / (2.0 * e_var)), 1.0)
    n_w = int(weighted.sum())
    p_w = float(off[weighted].mean()) if n_w else float("nan")
    return {"weighted_n": n_w, "weighted_off_count": int(off[weighted].sum()),
            "weighted_off_fraction": p_w,
            "weighted_off_err": float(np.sqrt(max(p_w * (1 - p_w), 1.0 / max(n_w, 1))
                                              / max(n_w, 1))) if n_w else float("nan"),
            "expected_off_count": float(p.sum()),
            "weighted_expected_off_count": float(p[weighted].sum())}


def statistics(per_route, klass, rng):
    """Per route and class: N, rms with bootstrap errors, ratio to isolated, outliers."""
    out = {}
    n_total = len(klass)
    draws = [rng.integers(0, n_total, n_total) for _ in range(BOOTSTRAP)]
    for route, (de1, de2, ok, galaxy, flags, e_var, weight) in per_route.items():
        stats = {}
        boot = {}
        for c, name in enumerate(CLASSES):
            sel = ok & (klass == c)
            d1, d2 = de1[sel], de2[sel]
            off = np.hypot(d1, d2) > OFF_LIMIT
            n = int(sel.sum())
            p = float(off.mean()) if n else float("nan")
            # Bootstrap over all objects (so the classes' draws are correlated as in the
            # ratio), then the class's own rms in each resampling.
            values, weighted_values = [], []
            use = sel & (weight > 0)
            for idx in draws:
                s = idx[sel[idx]]
                values.append(rms(de1[s], de2[s]))
                s = idx[use[idx]]
                weighted_values.append(rms(de1[s], de2[s]))
            boot[name] = np.asarray(values)
            boot["weighted " + name] = np.asarray(weighted_values)
            stats[name] = {
                "n": n, "rms": rms(d1, d2), "rms_err": float(np.nanstd(boot[name])),
                "off_fraction": p, "off_count": int(off.sum()),
                "off_err": float(np.sqrt(max(p * (1 - p), 1.0 / max(n, 1)) / max(n, 1))),
                "flagged": int(np.count_nonzero(flags[sel] != 0)),
                **weighted_outliers(d1, d2, e_var[sel], weight[sel]),
                "galaxies_without_estimate": int(np.count_nonzero(galaxy & ~ok
                                                                  & (klass == c))),
            }
        for name in CLASSES:
            use = ok & (klass == CLASSES.index(name)) & (weight > 0)
            stats[name]["weighted_rms"] = rms(de1[use], de2[use])
            stats[name]["weighted_rms_err"] = float(np.nanstd(boot["weighted " + name]))
        for name in CLASSES[1:]:
            ratio = boot[name] / boot["isolated"]
            stats[name]["ratio"] = stats[name]["rms"] / stats["isolated"]["rms"]
            stats[name]["ratio_err"] = float(np.nanstd(ratio))
            ratio = boot["weighted " + name] / boot["weighted isolated"]
            stats[name]["weighted_ratio"] = (stats[name]["weighted_rms"]
                                             / stats["isolated"]["weighted_rms"])
            stats[name]["weighted_ratio_err"] = float(np.nanstd(ratio))
        all_ok = ok
        off_all = np.hypot(de1[all_ok], de2[all_ok]) > OFF_LIMIT
        n_all = int(all_ok.sum())
        p_all = float(off_all.mean()) if n_all else float("nan")
        stats["all"] = {**weighted_outliers(de1[all_ok], de2[all_ok], e_var[all_ok],
                                            weight[all_ok]),
                        "n": n_all, "rms": rms(de1[all_ok], de2[all_ok]),
                        "off_fraction": p_all, "off_count": int(off_all.sum()),
                        "off_err": float(np.sqrt(max(p_all * (1 - p_all), 1.0 / max(n_all, 1))
                                                 / max(n_all, 1)))}
        out[route] = stats
    return out


def markdown(summary):
    lines = []
    lines.append(f"Fields: {summary['fields']} x {summary['galaxies']} galaxies at 30 "
                 f"/arcmin^2, pair fraction 0.25, {summary['exposures']} exposure(s), "
                 f"{'MCMC' if summary['mcmc'] else 'MAP'}, renderer "
                 f"{summary['renderer']}; load before/after each route in the JSON.")
    lines.append("")
    lines.append("| route | class | N | rms(e - e_true) | ratio to isolated | off > 0.3 | "
                 "expected from E_VAR | weight > 0: off > 0.3 (expected) | flagged |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for route, stats in summary["statistics"].items():
        for name in (*CLASSES, "all"):
            s = stats[name]
            ratio = (f"{s['ratio']:.2f} ± {s['ratio_err']:.2f}" if "ratio" in s else "")
            rms_text = (f"{s['rms']:.4f} ± {s['rms_err']:.4f}" if "rms_err" in s
                        else f"{s['rms']:.4f}")
            lines.append(f"| {route} | {name} | {s['n']} | {rms_text} | {ratio} | "
                         f"{100 * s['off_fraction']:.2f} ± {100 * s['off_err']:.2f} % "
                         f"({s['off_count']}) | {s['expected_off_count']:.1f} | "
                         f"{s['weighted_off_count']} of {s['weighted_n']} "
                         f"({s['weighted_expected_off_count']:.1f}) | {s.get('flagged', '')} |")
    lines.append("")
    lines.append("Rows with SHEAR_WEIGHT > 0 only (what a weighted shear estimate uses):")
    lines.append("")
    lines.append("| route | class | N | rms(e - e_true) | ratio to isolated |")
    lines.append("|---|---|---|---|---|")
    for route, stats in summary["statistics"].items():
        for name in CLASSES:
            s = stats[name]
            ratio = (f"{s['weighted_ratio']:.2f} ± {s['weighted_ratio_err']:.2f}"
                     if "weighted_ratio" in s else "")
            lines.append(f"| {route} | {name} | {s['weighted_n']} | {s['weighted_rms']:.4f} ± "
                         f"{s['weighted_rms_err']:.4f} | {ratio} |")
    lines.append("")
    lines.append("| route | objects | CPU s/object | wall s/object | load before -> after |")
    lines.append("|---|---|---|---|---|")
    for route, costs in summary["cost"].items():
        n = sum(c["objects"] for c in costs)
        cpu = sum(c["cpu_seconds"] for c in costs) / n
        wall = sum(c["wall_seconds"] for c in costs) / n
        loads = "; ".join(f"{c['load_before'][0]} -> {c['load_after'][0]}" for c in costs)
        lines.append(f"| {route} | {n} | {cpu:.4f} | {wall:.4f} | {loads} |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--galaxies", type=int, default=400, help="galaxies per field")
    parser.add_argument("--fields", type=int, default=3)
    parser.add_argument("--exposures", type=int, default=1)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--routes", default="fof1,fof3,footprint,mask,footprint+mask")
    parser.add_argument("--mcmc", action="store_true", help="default MCMC instead of MAP")
    parser.add_argument("--galsim", action="store_true", help="draw with GalSim")
    parser.add_argument("--quick", action="store_true", help="one field of 200 galaxies")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path,
                        help="keep each field's simulation in KEEP/field<N> (to re-measure "
                             "single objects) instead of a temporary directory; a field "
                             "already kept there is measured again without simulating")
    parser.add_argument("--objects", type=Path,
                        help="write every matched galaxy's row, truth and class to this "
                             "FITS table (to look at the outliers one by one)")
    args = parser.parse_args()
    if args.quick:
        args.galaxies, args.fields = 200, 1
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    for r in routes:
        if r.partition("@")[0] not in ROUTES:
            parser.error(f"--routes: unknown route {r!r} (known: {', '.join(ROUTES)})")
    bank = TemplateBank()
    per_route = {r: [] for r in routes}
    costs = {r: [] for r in routes}
    klasses = []
    object_tables = []
    for field in range(args.fields):
        with field_directory(args.keep, field) as directory:
            log(f"field {field}: simulating and detecting (load {load()})")
            exposures, psfs, catalogue, truth = simulate_and_detect(args, field, directory)
            klass, _ = classes(np.asarray(catalogue["RA"]), np.asarray(catalogue["DEC"]))
            klasses.append(klass)
            for route in routes:
                table, cost = measure(exposures, psfs, catalogue, route, args.mcmc, bank)
                log(f"field {field} route {route}: {cost}")
                per_route[route].append(errors_of(table, catalogue, truth))
                costs[route].append(cost)
                if args.objects:
                    object_tables.append(object_rows(table, catalogue, truth, klass,
                                                     field, route))
    klass = np.concatenate(klasses)
    merged = {r: tuple(np.concatenate([f[k] for f in per_route[r]])
                       for k in range(len(per_route[r][0]))) for r in routes}
    summary = {"fields": args.fields, "galaxies": args.galaxies, "exposures": args.exposures,
               "mcmc": args.mcmc, "renderer": "galsim" if args.galsim else "lensmc",
               "seed": args.seed, "routes": {r: route_settings(r) for r in routes},
               "statistics": statistics(merged, klass, np.random.default_rng(0)),
               "cost": costs, "cpus": os.cpu_count()}
    print(markdown(summary))
    path = args.json or (ROOT / "build" / "bench-neighbours" /
                         f"neighbours_g{args.galaxies}_f{args.fields}_e{args.exposures}_"
                         f"s{args.seed}{'_mcmc' if args.mcmc else ''}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=1) + "\n")
    log(f"wrote {path}")
    if args.objects:
        from astropy.table import vstack
        args.objects.parent.mkdir(parents=True, exist_ok=True)
        vstack(object_tables).write(args.objects, overwrite=True)
        log(f"wrote {args.objects}")


if __name__ == "__main__":
    main()
