"""The built-in demonstration: simulate a small Euclid-like field with known shears, measure
it, calibrate, and write the catalogue and plots.

``python -m lensmc.demo [--output DIR] [--workers N] [--fast] [--quick]`` (``make demo``
runs it). Several patches, each with its own constant shear, are simulated as FITS
exposures (4 per clone, Euclid-VIS-like noise, the built-in diffraction PSF) with the
paper's 4 clones per patch, rotated by 45 degrees (ellipticity phases 1, i, -1, -i), so that
the intrinsic shapes cancel within each clone set. Every object of the truth catalogue
(galaxies and stars, at their input positions, standing in for a detection catalogue) is
measured by the pipeline of ``lensmc measure`` (`measure_catalogue`: stamps, grouping, the
default MCMC, or MAP only with ``--fast``) on threads of this process; the shear bias m, c is
regressed with the clone sets as the independent points; the catalogue (FITS) and plots
(PNG) go to the output folder.

Why these numbers: after shape-noise cancellation the scatter of a clone set's mean
ellipticity is the pixel noise's, sigma_n / 2 with sigma_n ~ 0.01 per object at the demo's
magnitudes (20-22.5, SNR ~ 100-1500), so sigma_m ~ sigma_n / (g_rms sqrt(N)) with g_rms =
|g| / sqrt(2) per component. |g| = 0.1 (the accuracy benchmark's value: the 4-clone mean
response is linear to better than 1e-3 there) and 8 x 16 galaxies x 4 clones = 512 galaxy
images give sigma_m ~ 0.006 per component in about two minutes of two cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
from astropy.coordinates import SkyCoord
from astropy.table import Table, vstack

from .calibration import MATCH_RADIUS, ShearBias, shear_bias, star_galaxy_metrics
from .measure import MeasureConfig
from .pipeline import PipelineConfig, load_exposure, load_psf, measure_catalogue, write_catalogue
from .plots import plot_chi2_histogram, plot_ellipticity_scatter, plot_mc_plane, plot_residuals
from .simulation import ExposureFiles, SimulationConfig, SimulationResult, simulate_field

__all__ = ["run_demo", "complete_clone_sets", "main"]


def run_demo(output: Union[str, "os.PathLike[str]"] = "lensmc-demo", workers: int = 2,
             patches: int = 8, galaxies: int = 16, seed: int = 1, shear: float = 0.1,
             progress: bool = True, fast: bool = False, stars: int = 2,
             magnitudes: Tuple[float, float] = (20.0, 22.5)) -> Tuple[Table, ShearBias, float]:
    """Simulate, measure and calibrate; returns (catalogue, ShearBias, seconds).

    Parameters
    ----------
    output : path
        Folder for the simulation, the catalogue and the plots.
    workers : int
        Threads measuring (the results do not depend on it).
    patches, galaxies, stars : int
        Patches (one shear each), and galaxies and stars per patch; each patch has 4
        clones.
    seed : int
    shear : float
        |g| of every patch (random angle).
    progress : bool
        Progress bars and per-call summaries of the pipeline.
    fast : bool
        MAP only (``lensmc measure --fast``) instead of the default MCMC.
    magnitudes : (float, float)
        Galaxy magnitude range.

    Notes
    -----
    See the module docstring for why |g| = 0.1, 4 clones and magnitudes 20-22.5: with the
    defaults the errors of m1 and m2 are below 0.01.
    """
    output = Path(output)
    config = SimulationConfig()
    config.n_patches = patches
    config.layout.kind = "grid"
    config.layout.n_galaxies = galaxies
    config.layout.n_stars = stars
    config.shear.n_clones = 4
    config.shear.magnitude = shear
    config.population.galaxy_magnitudes = (float(magnitudes[0]), float(magnitudes[1]))
    clones, n_exp = config.shear.n_clones, config.instrument.n_exposures
    start = time.perf_counter()
    sim = simulate_field(config, output / "simulation", seed=seed)
    simulated = time.perf_counter() - start
    if progress:
        print(f"simulated {len(sim.truth)} objects in {patches} patches x {clones} clones x "
              f"{n_exp} exposures, |g| = {shear} ({simulated:.1f} s)")
    measure_config = MeasureConfig()
    measure_config.map_only = fast
    pipeline_config = PipelineConfig(tile_size=8.0)

    tables = []
    groups: Dict[Tuple[int, int], List[ExposureFiles]] = {}
    for f in sim.exposures:
        groups.setdefault((f.patch, f.clone), []).append(f)
    measure_start = time.perf_counter()
    for (patch, clone), files in sorted(groups.items()):
        truth = sim.truth[(sim.truth["PATCH_ID"] == patch) & (sim.truth["CLONE_ID"] == clone)]
        exposures = [load_exposure(f.image) for f in files]
        psfs = [load_psf(f.psf) for f in files]
        # Threads of this process: every (patch, clone) is its own small run, and worker
        # processes would each pay the interpreter and import start-up again. A patch is
        # smaller than the default 60" tile, and the threads share out tiles: 8" tiles
        # give each thread several (the tiling never changes the rows).
        table = measure_catalogue(exposures, psfs, truth["OBJECT_ID", "RA", "DEC"],
                                  measure_config=measure_config, config=pipeline_config,
                                  threads=workers, progress=progress)
        tables.append(table)
    measured = time.perf_counter() - measure_start
    catalogue = vstack(tables, metadata_conflicts="silent")
    write_catalogue(catalogue, output / "shear_catalogue.fits")

    # Calibration. The truth catalogue was the detection catalogue, so rows join on
    # OBJECT_ID (clones share positions, so a positional match across clones would pair a
    # galaxy with its rotated twin); the fitted positions are checked against the truth.
    truth = sim.truth[np.searchsorted(sim.truth["OBJECT_ID"], catalogue["OBJECT_ID"])]
    separation = SkyCoord(catalogue["RA"], catalogue["DEC"], unit="deg").separation(
        SkyCoord(truth["RA"], truth["DEC"], unit="deg")).arcsec
    matched = separation < MATCH_RADIUS
    weight = np.where(matched & ~truth["IS_STAR"], catalogue["SHEAR_WEIGHT"], 0.0)
    e = np.column_stack([catalogue["G1"], catalogue["G2"]])
    g = np.column_stack([truth["G1"], truth["G2"]])
    sets = np.asarray(truth["PATCH_ID"], dtype=np.int64) * 1_000_000 + truth["SOURCE_ID"]
    weight, broken = complete_clone_sets(weight, sets, clones)
    bias = shear_bias(e, g, weight, groups=sets)
    sized = np.isfinite(catalogue["RE"])  # unmeasurable rows are flagged, with NaN RE
    sg = star_galaxy_metrics(catalogue["RE"][sized], truth["IS_STAR"][sized])

    galaxies_used = int(np.sum(weight > 0))
    n_objects = len(catalogue)
    flagged = int(np.sum(catalogue["FIT_FLAGS"] != 0))
    mode = "MAP only" if fast else "MCMC"
    print(f"m1 = {bias.m1:+.4f} ± {bias.m1_err:.4f}   m2 = {bias.m2:+.4f} ± {bias.m2_err:.4f}   "
          f"m = {bias.m:+.4f} ± {bias.m_err:.4f}")
    print(f"c1 = {bias.c1:+.5f} ± {bias.c1_err:.5f}   c2 = {bias.c2:+.5f} ± {bias.c2_err:.5f}")
    print(f"{galaxies_used} galaxies with weight > 0 in {bias.n_points} complete clone sets "
          f"({broken} incomplete sets left out); "
          f"star/galaxy (RE_CIRC > 0.15\"): TPR {sg.tpr:.3f}  FPR {sg.fpr:.3f}  "
          f"purity {sg.purity:.3f}; {int(matched.sum())} of {n_objects} within "
          f"{MATCH_RADIUS}\" of the truth; {flagged} rows flagged (informational included)")
    plots = output / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    plot_mc_plane({"demo": bias}, plots / "m_c_plane.png")
    galaxies_mask = weight > 0
    plot_ellipticity_scatter(truth["E1_SHEARED"][galaxies_mask] + 1j * truth["E2_SHEARED"][galaxies_mask],
                             e[galaxies_mask, 0] + 1j * e[galaxies_mask, 1],
                             plots / "ellipticity_in_out.png", weight=weight[galaxies_mask])
    plot_chi2_histogram(np.asarray(catalogue["CHI2"]), plots / "chi2_histogram.png")
    _residual_panels(sim, catalogue, plots / "residuals.png")
    seconds = time.perf_counter() - start
    print(f"demo: {n_objects} objects ({n_objects - int(np.sum(truth['IS_STAR']))} galaxies) in "
          f"{patches} patches x {clones} clones, {len(sim.exposures)} FITS exposures, {mode} on "
          f"{workers} threads: {seconds:.0f} s (simulation {simulated:.0f} s, measurement "
          f"{measured:.0f} s); catalogue {output / 'shear_catalogue.fits'}, plots {plots}/")
    return catalogue, bias, seconds


def complete_clone_sets(weight: np.ndarray, sets: np.ndarray,
                        clones: int) -> Tuple[np.ndarray, int]:
    """Weights with every clone set that lacks a weighted member set to zero.

    Shape noise cancels only in the mean of all the clones of a galaxy: a set with one
    clone below the star/galaxy size cut (a galaxy near the cut, whose fitted size scatters
    across it) would add that galaxy's whole intrinsic ellipticity, |e| ~ 0.3, to the
    regression, and one such set among a hundred triples sigma_m. The test uses the
    clones' measured sizes, which do not depend on the direction of the shear.

    Returns the new weights and the number of clone sets left out.
    """
    labels, index = np.unique(sets, return_inverse=True)
    kept = np.bincount(index, weights=(weight > 0).astype(float), minlength=len(labels))
    broken = (kept > 0) & (kept < clones)
    return np.where(broken[index], 0.0, weight), int(np.sum(broken))


def _residual_panels(sim: SimulationResult, catalogue: Table, path: Path, count: int = 3) -> None:
    """Data, model and residual, in the first exposure, of the `count` highest-SNR galaxies."""
    from .pipeline.local_wcs import local_jacobian
    from .pipeline.stamps import cut_stamp
    from .measure import Exposure, model_images
    from .rendering import PSFConvolver, TemplateBank

    first = sim.exposures[0]
    first_set = (sim.truth["PATCH_ID"] == first.patch) & (sim.truth["CLONE_ID"] == first.clone)
    ids = set(int(i) for i in sim.truth["OBJECT_ID"][first_set])
    rows = catalogue[np.isin(catalogue["OBJECT_ID"], list(ids)) & (catalogue["FLUX"] > 0)
                     & (catalogue["RE"] > 0.15)]
    rows = rows[np.argsort(-rows["SNR"])[:count]]
    if len(rows) == 0:
        return
    exposure = load_exposure(first.image)
    psf = load_psf(first.psf)
    bank = TemplateBank()
    factor = exposure.electron_rate_factor(exposure.zero_point)
    data, models, weights, titles = [], [], [], []
    n = int(max(rows["STAMP_SIZE"]))
    conv = PSFConvolver(psf.image, stamp_size=n, oversampling=psf.oversampling)
    for row in rows:
        x, y = (float(v) for v in exposure.wcs.world_to_pixel_values(row["RA"], row["DEC"]))
        stamp = cut_stamp(exposure, x, y, n, set(), factor)
        jacobian, _ = local_jacobian(exposure.wcs, x, y, row["RA"], row["DEC"])
        # The galaxy at its fitted position (x, y), modelled by the likelihood the fit used.
        position = (x - stamp.origin[0], y - stamp.origin[1])
        (model,) = model_images([Exposure(stamp.data, stamp.weight, conv, jacobian, [position])],
                                [[row["G1"], row["G2"], row["RE"], 0.0, 0.0]],
                                [[row["FLUX_DISC"], row["FLUX_BULGE"]]], bank)
        data.append(stamp.data)
        models.append(model)
        weights.append(stamp.weight)
        titles.append(f"id {row['OBJECT_ID']}, SNR {row['SNR']:.0f}")
    plot_residuals(np.array(data), np.array(models), np.array(weights), path, titles=titles)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the demonstration from the command line; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m lensmc.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--output", default="lensmc-demo", help="output folder (default: %(default)s)")
    parser.add_argument("--workers", type=int, default=2, help="threads (default: %(default)s)")
    parser.add_argument("--patches", type=int, default=8)
    parser.add_argument("--galaxies", type=int, default=16, help="galaxies per patch")
    parser.add_argument("--stars", type=int, default=2, help="stars per patch")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--shear", type=float, default=0.1, help="|g| of each patch")
    parser.add_argument("--fast", action="store_true", help="MAP only, no MCMC")
    parser.add_argument("--quick", action="store_true", help="2 patches of 8 galaxies")
    parser.add_argument("--progress", action="store_true", help="progress bars")
    args = parser.parse_args(argv)
    if args.quick:
        args.patches, args.galaxies = 2, 8
    run_demo(args.output, args.workers, args.patches, args.galaxies, args.seed, args.shear,
             progress=args.progress, fast=args.fast, stars=args.stars)
    return 0


if __name__ == "__main__":
    sys.exit(main())
