"""The built-in demonstration: simulate a small Euclid-like field with known shears, measure
it, calibrate, and write the catalogue and plots.

``python -m lensmc.demo [--output DIR] [--workers N] [--quick]`` (``make demo`` runs it).
Several patches, each with its own constant shear, are simulated in 4 dithered exposures
with pairs of 90°-rotated clones; every object of the truth catalogue (galaxies and stars,
at their input positions, standing in for a detection catalogue) is measured with the
default MCMC; the shear bias m, c is regressed with the clone pairs as the independent
points; the catalogue (FITS) and plots (PNG) go to the output folder.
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
from .pipeline import load_exposure, load_psf, measure_catalogue, write_catalogue
from .plots import plot_chi2_histogram, plot_ellipticity_scatter, plot_mc_plane, plot_residuals
from .simulation import ExposureFiles, SimulationConfig, SimulationResult, simulate_field

__all__ = ["run_demo", "main"]


def run_demo(output: Union[str, "os.PathLike[str]"] = "lensmc-demo", workers: int = 2,
             patches: int = 8, galaxies: int = 25, seed: int = 1, shear: float = 0.05,
             progress: bool = True) -> Tuple[Table, ShearBias, float]:
    """Simulate, measure and calibrate; returns (catalogue, ShearBias, seconds).

    A few hundred galaxies constrain m only to a few percent at the survey's |g| = 0.02, so
    the demo shears by |g| = `shear` (0.05) and draws galaxies to magnitude 23.5: the bias
    errors then say something about the method rather than only about the sample size.
    """
    output = Path(output)
    config = SimulationConfig()
    config.n_patches = patches
    config.layout.kind = "grid"
    config.layout.n_galaxies = galaxies
    config.shear.n_clones = 2
    config.shear.magnitude = shear
    config.population.galaxy_magnitudes = (20.0, 23.5)
    start = time.perf_counter()
    sim = simulate_field(config, output / "simulation", seed=seed)
    simulated = time.perf_counter() - start
    print(f"simulated {len(sim.truth)} objects in {patches} patches x 2 clones x "
          f"{config.instrument.n_exposures} exposures, |g| = {shear} ({simulated:.1f} s)")

    tables = []
    groups: Dict[Tuple[int, int], List[ExposureFiles]] = {}
    for f in sim.exposures:
        groups.setdefault((f.patch, f.clone), []).append(f)
    measure_start = time.perf_counter()
    for (patch, clone), files in sorted(groups.items()):
        truth = sim.truth[(sim.truth["PATCH_ID"] == patch) & (sim.truth["CLONE_ID"] == clone)]
        exposures = [load_exposure(f.image) for f in files]
        psfs = [load_psf(f.psf) for f in files]
        table = measure_catalogue(exposures, psfs, truth["OBJECT_ID", "RA", "DEC"],
                                  workers=workers, progress=progress)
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
    pairs = truth["PATCH_ID"] * 1_000_000 + truth["SOURCE_ID"]
    bias = shear_bias(e, g, weight, groups=pairs)
    sized = np.isfinite(catalogue["RE"])  # unmeasurable rows are flagged, with NaN RE
    sg = star_galaxy_metrics(catalogue["RE"][sized], truth["IS_STAR"][sized])

    galaxies_used = int(np.sum(weight > 0))
    n_objects = len(catalogue)
    print(f"measured {n_objects} objects in {measured:.1f} s "
          f"({measured / n_objects * workers:.3f} s per object per worker, {workers} workers); "
          f"{galaxies_used} galaxies with weight > 0")
    print(f"m1 = {bias.m1:+.4f} ± {bias.m1_err:.4f}   m2 = {bias.m2:+.4f} ± {bias.m2_err:.4f}")
    print(f"c1 = {bias.c1:+.5f} ± {bias.c1_err:.5f}   c2 = {bias.c2:+.5f} ± {bias.c2_err:.5f}")
    print(f"star/galaxy (RE > 0.15\"): TPR {sg.tpr:.3f}  FPR {sg.fpr:.3f}  purity {sg.purity:.3f}")
    print(f"positions within {MATCH_RADIUS}\" of the truth: {int(matched.sum())} of {n_objects}")
    flagged = int(np.sum(catalogue["FIT_FLAGS"] != 0))
    print(f"flagged rows: {flagged} of {n_objects} (informational flags included)")

    plots = output / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    plot_mc_plane({"demo": bias}, plots / "m_c_plane.png")
    galaxies_mask = weight > 0
    plot_ellipticity_scatter(truth["E1_SHEARED"][galaxies_mask] + 1j * truth["E2_SHEARED"][galaxies_mask],
                             e[galaxies_mask, 0] + 1j * e[galaxies_mask, 1],
                             plots / "ellipticity_in_out.png", weight=weight[galaxies_mask])
    plot_chi2_histogram(np.asarray(catalogue["CHI2"]), plots / "chi2_histogram.png")
    _residual_panels(sim, catalogue, plots / "residuals.png")
    print(f"wrote {output / 'shear_catalogue.fits'} and plots in {plots}/")
    return catalogue, bias, time.perf_counter() - start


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
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--patches", type=int, default=8)
    parser.add_argument("--galaxies", type=int, default=25, help="galaxies per patch")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--shear", type=float, default=0.05, help="|g| of each patch")
    parser.add_argument("--quick", action="store_true", help="2 patches of 10 galaxies")
    args = parser.parse_args(argv)
    if args.quick:
        args.patches, args.galaxies = 2, 10
    _, _, seconds = run_demo(args.output, args.workers, args.patches, args.galaxies, args.seed,
                             args.shear)
    print(f"total runtime {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
