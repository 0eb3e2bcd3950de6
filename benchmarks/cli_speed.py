"""``lensmc measure`` (the command line) against the published LensMC 25.10 on the same
simulated survey exposures, one core each.

Run with the repository's ``.venv`` (it has GalSim; it re-executes itself with it otherwise)::

    .venv/bin/python benchmarks/cli_speed.py --n 60            # ~30-40 min on 2 busy cores
    .venv/bin/python benchmarks/cli_speed.py --n 8 --block 4   # a smoke run

In one run it:

1. simulates one grid patch of ``--n`` isolated bulge+disc galaxies at mag 20-24 with
   ``lensmc simulate --renderer galsim`` (Euclid-VIS-like noise, the built-in diffraction
   PSF, 4 exposures with sub-pixel dithers, no stars), into ``build/bench-cli/``;
2. writes a bad-pixel mask per exposure (cosmic-ray tracks on about 1 % of the pixels and
   two bad columns, different in every exposure; seeded) and a catalogue of the true
   positions (OBJECT_ID, RA, DEC);
3. for each case (1 exposure: the first; 4 exposures) and mode (default MCMC; MAP only)
   measures the objects in blocks of ``--block``, alternating the two codes block by block
   so that the load of the machine falls on both alike:

   * ours: ``lensmc measure --image ... --psf ... --weight ... --mask ... --catalog BLOCK
     --workers 1 --threads 1 --tile-size 1 --log-file ...`` (plus ``--fast`` for the MAP,
     ``--chains`` for MCMC), a new process per block. The grid spacing is over 1", so each
     1" sky tile holds one object, and the tile records of ``--log-file`` give the seconds
     per object (stamp extraction, background, PSF, fit; everything after the inputs are
     open). The whole command's wall time per object, start-up included, is reported too.
   * published: ``benchmarks/published_exposures.py`` in ``benchmarks/.venv-published``,
     ``measure_shear`` with one ``Image`` per exposure (the same ADU pixels, its own stamp
     extraction, the same RA/Dec, the known rms and background level from the headers, the
     same masks), one ``PSF`` per exposure, default MCMC or ``mode='fast'``.

4. reports, per case and mode: seconds per object (mean, median) and their ratios,
   likelihood calls per object, ESS per second for e1 and e2 (the same estimator applied to
   both codes' chains: Geyer's initial monotone sequence, in ``chain_ess``), and
   failures; markdown on stdout, everything in ``build/bench-cli/results_*.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PUBLISHED_PYTHON = HERE / ".venv-published" / "bin" / "python"
OUT = ROOT / "build" / "bench-cli"


def reexec_with_venv() -> None:
    """Run under the repository's .venv (GalSim, our lensmc) whatever started us."""
    if VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), *sys.argv])


def lensmc_command() -> List[str]:
    """The installed ``lensmc`` entry point next to this interpreter."""
    return [str(Path(sys.executable).with_name("lensmc"))]


# ---------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------

def simulate(directory: Path, n: int, seed: int) -> None:
    """``lensmc simulate`` of one grid patch, 4 dithered exposures, no stars (if not there)."""
    if (directory / "truth.fits").exists():
        return
    directory.mkdir(parents=True, exist_ok=True)
    command = lensmc_command() + [
        "simulate", "--output", str(directory), "--layout", "grid", "--galaxies", str(n),
        "--stars", "0", "--patches", "1", "--clones", "1", "--exposures", "4",
        "--dither", "subpixel", "--magnitudes", "20", "24", "--renderer", "galsim",
        "--seed", str(seed), "--workers", "1"]
    subprocess.run(command, check=True)


def exposure_files(directory: Path) -> List[Dict[str, Path]]:
    """Image, weight, PSF and mask paths of the patch's exposures, in order."""
    files = []
    for e in range(4):
        stem = directory / f"patch000_clone0_exp{e}"
        files.append(dict(image=stem.with_suffix(".fits"),
                          weight=Path(f"{stem}_weight.fits"),
                          mask=Path(f"{stem}_mask.fits"),
                          psf=directory / "patch000_psf.fits"))
    return files


def write_masks(files: Sequence[Dict[str, Path]], seed: int) -> Dict[str, float]:
    """A bad-pixel map per exposure: short cosmic-ray tracks on ~1 % of the pixels and two
    bad columns, independent between exposures. Returns the masked fraction per exposure."""
    from astropy.io import fits

    fractions = {}
    for e, f in enumerate(files):
        with fits.open(f["image"]) as hdul:
            shape = hdul[0].data.shape
            header = hdul[0].header
        rng = np.random.default_rng([seed, 7919, e])
        mask = np.zeros(shape, dtype=np.int16)
        ny, nx = shape
        # Tracks of 1-6 pixels at a random angle: about 1 % of the pixels in all.
        n_tracks = int(0.01 * nx * ny / 3.5)
        y0 = rng.uniform(0, ny, n_tracks)
        x0 = rng.uniform(0, nx, n_tracks)
        length = rng.integers(1, 7, n_tracks)
        angle = rng.uniform(0, np.pi, n_tracks)
        for k in range(n_tracks):
            t = np.arange(length[k])
            xs = np.clip(np.round(x0[k] + t * np.cos(angle[k])).astype(int), 0, nx - 1)
            ys = np.clip(np.round(y0[k] + t * np.sin(angle[k])).astype(int), 0, ny - 1)
            mask[ys, xs] = 1
        for column in rng.integers(0, nx, 2):
            mask[:, column] = 2
        keep = fits.Header()
        for key in ("CTYPE1", "CTYPE2", "CRVAL1", "CRVAL2", "CRPIX1", "CRPIX2",
                    "CD1_1", "CD1_2", "CD2_1", "CD2_2"):
            if key in header:
                keep[key] = header[key]
        fits.PrimaryHDU(mask, header=keep).writeto(f["mask"], overwrite=True)
        fractions[f["mask"].name] = float((mask != 0).mean())
    return fractions


def write_catalogues(directory: Path, block: int, limit: int) -> List[Path]:
    """The first `limit` true galaxy positions, cut into catalogues of `block` objects."""
    from astropy.table import Table

    truth = Table.read(directory / "truth.fits")
    truth = truth[~np.asarray(truth["IS_STAR"], dtype=bool)][:limit]
    paths = []
    for start in range(0, len(truth), block):
        part = Table({"OBJECT_ID": np.asarray(truth["OBJECT_ID"][start:start + block],
                                              dtype=np.int64),
                      "RA": np.asarray(truth["RA"][start:start + block], dtype=float),
                      "DEC": np.asarray(truth["DEC"][start:start + block], dtype=float)})
        path = directory / f"catalogue_block{start // block:03d}.fits"
        part.write(path, overwrite=True)
        paths.append(path)
    return paths


# ---------------------------------------------------------------------------------------
# Effective sample size (the same estimator for both codes' chains)
# ---------------------------------------------------------------------------------------

def chain_ess(x: np.ndarray) -> float:
    """ESS of a single chain by Geyer's initial monotone positive sequence estimator of the
    integrated autocorrelation time (autocovariances by FFT)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n < 4 or np.var(x) == 0:
        return float("nan")
    y = x - x.mean()
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(y, size)
    acov = np.fft.irfft(f * np.conj(f), size)[:n] / n
    rho = acov / acov[0]
    # Sums of adjacent pairs, truncated at the first non-positive one, made monotone.
    pairs = rho[:n - 1:2][: (n - 1) // 2] + rho[1:n:2][: (n - 1) // 2]
    positive = np.argmax(pairs <= 0) if np.any(pairs <= 0) else len(pairs)
    pairs = np.minimum.accumulate(pairs[:positive])
    tau = -1.0 + 2.0 * float(np.sum(pairs))
    return float(n / max(tau, 1.0 / np.log10(max(n, 10))))


# ---------------------------------------------------------------------------------------
# The two codes
# ---------------------------------------------------------------------------------------

def run_ours(files: Sequence[Dict[str, Path]], catalogue: Path, mode: str, work: Path,
             seed: int) -> Dict[str, Any]:
    """``lensmc measure`` on one block; per-object seconds from the tile log."""
    from astropy.io import fits
    from astropy.table import Table

    output = work / f"ours_{catalogue.stem}.fits"
    log = work / f"ours_{catalogue.stem}.log"
    for p in (output, log):
        if p.exists():
            p.unlink()
    command = lensmc_command() + ["measure"]
    for f in files:
        command += ["--image", str(f["image"]), "--weight", str(f["weight"]),
                    "--mask", str(f["mask"])]
    command += ["--psf", str(files[0]["psf"]), "--catalog", str(catalogue),
                "--output", str(output), "--workers", "1", "--threads", "1",
                "--tile-size", "1", "--log-file", str(log), "--no-progress",
                "--seed", str(seed)]
    command += ["--fast"] if mode == "fast" else ["--chains"]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    t0, c0 = time.perf_counter(), os.times()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    c1 = os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    table = Table.read(output, hdu=1)
    tiles = [json.loads(line) for line in log.read_text().splitlines()
             if line.startswith("{") and '"event": "tile"' in line]
    per_object = [t["measure_seconds"] / t["objects"] for t in tiles for _ in range(t["objects"])
                  if t["objects"] > 0]
    out: Dict[str, Any] = {
        "command_wall": wall, "command_cpu": cpu, "objects": len(table),
        "seconds": per_object, "one_object_per_tile": all(t["objects"] <= 1 for t in tiles),
        "likelihood_calls": [int(v) for v in table["LIKELIHOOD_CALLS"]],
        "flags": [int(v) for v in table["FIT_FLAGS"]],
        "e1": [float(v) for v in table["G1"]], "e2": [float(v) for v in table["G2"]],
        "ess_e1_own": [float(v) for v in table["ESS_E1"]],
        "ess_e2_own": [float(v) for v in table["ESS_E2"]],
    }
    if mode == "mcmc":
        with fits.open(output) as hdul:
            chains = Table(hdul["CHAINS"].data)
        ess1, ess2 = [], []
        for object_id in table["OBJECT_ID"]:
            rows = chains[chains["OBJECT_ID"] == object_id]
            ess1.append(chain_ess(np.asarray(rows["E1"])))
            ess2.append(chain_ess(np.asarray(rows["E2"])))
        out["ess_e1"], out["ess_e2"] = ess1, ess2
    return out


def run_published(files: Sequence[Dict[str, Path]], catalogue: Path, mode: str, work: Path,
                  seed: int) -> Dict[str, Any]:
    """``published_exposures.py`` on one block, in the published venv."""
    output = work / f"published_{catalogue.stem}.json"
    command = [str(PUBLISHED_PYTHON), str(HERE / "published_exposures.py"),
               "--catalog", str(catalogue), "--out", str(output), "--mode", mode,
               "--seed", str(seed)]
    for f in files:
        command += ["--image", str(f["image"]), "--weight", str(f["weight"]),
                    "--mask", str(f["mask"]), "--psf", str(f["psf"])]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    result = json.loads(output.read_text())
    if mode == "mcmc":
        result["ess_e1"] = [chain_ess(np.asarray(c)) for c in result.pop("chain_e1")]
        result["ess_e2"] = [chain_ess(np.asarray(c)) for c in result.pop("chain_e2")]
    return result


def merge(blocks: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Concatenate the per-object lists of the blocks; sum the scalars."""
    merged: Dict[str, Any] = {}
    for b in blocks:
        for key, value in b.items():
            if isinstance(value, list):
                merged.setdefault(key, []).extend(value)
            elif isinstance(value, bool):
                merged[key] = merged.get(key, True) and value
            elif isinstance(value, (int, float)):
                merged[key] = merged.get(key, 0) + value
    return merged


# ---------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------

def summary(r: Dict[str, Any]) -> Dict[str, float]:
    t = np.asarray(r["seconds"], dtype=float)
    calls = np.asarray(r["likelihood_calls"], dtype=float)
    s = {"n": int(len(t)), "mean_s": float(np.mean(t)), "median_s": float(np.median(t)),
         "calls_mean": float(np.nanmean(calls)), "calls_median": float(np.nanmedian(calls)),
         "failures": int(np.sum(~np.isfinite(np.asarray(r["e1"], dtype=float))))}
    if "ess_e1" in r:
        for c in ("e1", "e2"):
            ess = np.asarray(r[f"ess_{c}"], dtype=float)
            good = np.isfinite(ess)
            s[f"ess_{c}_median"] = float(np.median(ess[good])) if good.any() else float("nan")
            # Total ESS over total time, and the median of the per-object rates.
            s[f"ess_per_s_{c}"] = float(np.sum(ess[good]) / np.sum(t[good])) if good.any() \
                else float("nan")
            s[f"ess_per_s_{c}_median"] = float(np.median(ess[good] / t[good])) \
                if good.any() else float("nan")
    if "command_wall" in r:
        s["command_wall_per_object"] = r["command_wall"] / max(len(t), 1)
        # The whole command's CPU (start-up, reading, writing included): an upper bound.
        s["cpu_per_object"] = r["command_cpu"] / max(len(t), 1)
    if "cpu_seconds" in r:
        s["cpu_per_object"] = float(np.mean(r["cpu_seconds"]))
    return s


def report(results: Dict[str, Any]) -> str:
    lines = ["| case | mode | code | n | s/object mean | median | ratio mean | ratio median | "
             "CPU s/object | CPU ratio | calls/object mean | median | ESS e1 | ESS e2 | "
             "ESS/s e1 | ESS/s e2 | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    goals = []
    for key, case in results["cases"].items():
        nexp, mode = key.split("/")
        ours, pub = summary(case["ours"]), summary(case["published"]) \
            if case.get("published") else None
        for name, s in (("lensmc", ours), ("LensMC 25.10", pub)):
            if s is None:
                continue
            ratio_mean = pub["mean_s"] / ours["mean_s"] if pub else float("nan")
            ratio_median = pub["median_s"] / ours["median_s"] if pub else float("nan")
            ess = [f"{s.get(k, float('nan')):.1f}" if mode == "mcmc" else "-"
                   for k in ("ess_e1_median", "ess_e2_median", "ess_per_s_e1", "ess_per_s_e2")]
            lines.append(
                f"| {nexp} exp. | {mode} | {name} | {s['n']} | {s['mean_s']:.3f} | "
                f"{s['median_s']:.3f} | "
                + (f"{ratio_mean:.1f}× | {ratio_median:.1f}× | " if name == "lensmc"
                   else "| | ")
                + f"{s['cpu_per_object']:.3f} | "
                + (f"{pub['cpu_per_object'] / ours['cpu_per_object']:.1f}× | "
                   if name == "lensmc" and pub else "| ")
                + f"{s['calls_mean']:.0f} | {s['calls_median']:.0f} | " + " | ".join(ess)
                + f" | {s['failures']} |")
        if pub:
            goal = 100.0 if mode == "fast" else 30.0
            ratio = pub["mean_s"] / ours["mean_s"]
            goals.append(f"- {nexp} exposure(s), {mode}: {ratio:.1f}× per object (mean; "
                         f"median {pub['median_s'] / ours['median_s']:.1f}×) against the "
                         f"goal of {goal:.0f}×: {'met' if ratio >= goal else 'missed'}; "
                         f"lensmc command wall per object, start-up included: "
                         f"{ours['command_wall_per_object']:.3f} s")
    return "\n".join(lines + [""] + goals)


def main() -> None:
    reexec_with_venv()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=60, help="galaxies (default 60)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--block", type=int, default=10, help="objects per alternation block")
    parser.add_argument("--limit", type=int, help="measure only the first N galaxies")
    parser.add_argument("--cases", default="1,4", help="exposure counts, comma list")
    parser.add_argument("--modes", default="mcmc,fast", help="comma list of mcmc, fast")
    parser.add_argument("--skip-published", action="store_true")
    parser.add_argument("--json", help="results file (default build/bench-cli/results_*.json)")
    args = parser.parse_args()

    if not args.skip_published and not PUBLISHED_PYTHON.exists():
        subprocess.run(["bash", str(HERE / "setup_published_venv.sh")], check=True)
    directory = OUT / f"sims_n{args.n}_seed{args.seed}"
    simulate(directory, args.n, args.seed)
    files = exposure_files(directory)
    masked = write_masks(files, args.seed)
    catalogues = write_catalogues(directory, args.block, args.limit or args.n)
    work = directory / "runs"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()

    results: Dict[str, Any] = {"n": args.n, "seed": args.seed, "block": args.block,
                               "masked_fraction": masked, "cases": {},
                               "load_before": os.getloadavg()}
    start = time.time()
    for nexp in [int(c) for c in args.cases.split(",")]:
        for mode in [m.strip() for m in args.modes.split(",")]:
            ours_blocks, pub_blocks = [], []
            for k, catalogue in enumerate(catalogues):
                # Alternate which code goes first, so that neither always follows the other.
                order = ("ours", "published") if k % 2 == 0 else ("published", "ours")
                for who in order:
                    if who == "ours":
                        ours_blocks.append(run_ours(files[:nexp], catalogue, mode, work,
                                                    args.seed))
                    elif not args.skip_published:
                        pub_blocks.append(run_published(files[:nexp], catalogue, mode, work,
                                                        args.seed))
                print(f"{nexp} exp. {mode}: block {k + 1}/{len(catalogues)} done, "
                      f"{time.time() - start:.0f} s, load {os.getloadavg()[0]:.1f}",
                      file=sys.stderr, flush=True)
            results["cases"][f"{nexp}/{mode}"] = {
                "ours": merge(ours_blocks),
                "published": merge(pub_blocks) if pub_blocks else None}
    results["load_after"] = os.getloadavg()
    results["elapsed_seconds"] = time.time() - start
    results["summary"] = {k: {"ours": summary(c["ours"]),
                              "published": summary(c["published"]) if c["published"] else None}
                          for k, c in results["cases"].items()}
    path = Path(args.json) if args.json else OUT / f"results_n{args.n}_seed{args.seed}.json"
    path.write_text(json.dumps(results))
    print(report(results))
    print(f"\nload average before {results['load_before']}, after {results['load_after']}; "
          f"{results['elapsed_seconds']:.0f} s; masked fraction per exposure {masked}; "
          f"results in {path}")


if __name__ == "__main__":
    main()
