"""``threads=T`` of one process: speed-up, identical rows and memory per extra thread.

Run with the repository's ``.venv`` (it re-executes itself with it otherwise)::

    .venv/bin/python benchmarks/thread_speed.py --n 24            # ~5-10 min on 2 busy cores

It measures, in **one process** and on the same inputs, ``measure_catalogue(...,
threads=T)`` for T = 1 and 2 (default MCMC; ``--fast`` for MAP only), alternating
1, 2, 1, 2, ... for ``--repeats`` rounds so that the machine's load falls on both alike. The
inputs are those of ``cli_speed.py`` (the same simulation, made if missing: a grid of
isolated bulge+disc galaxies at mag 20-24, 4 dithered exposures with bad-pixel masks),
loaded once with ``load_exposure``/``load_psf`` and shared by every run, as is the
``TemplateBank``.

Reported per T: wall and CPU seconds of the run (medians over the rounds), the wall
speed-up over T = 1, the CPU time per object (how much extra work the threads cost), whether
every row is bit-identical to the T = 1 rows, and the rise of the process's peak resident
set during the run (VmHWM after a reset through ``/proc/self/clear_refs``; the first round
of each T, since later rounds reuse what the first allocated) and its difference from T = 1:
the memory per extra thread.

On a shared machine the wall speed-up mostly shows the share of the CPU that two threads
get next to the other processes; the CPU time per object (work inflation) and the load
average, printed with the results, say how to read it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"


def reexec_with_venv() -> None:
    if VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), *sys.argv])


def peak_reset() -> int:
    """Reset VmHWM to the current RSS; returns the current RSS in kB."""
    with open("/proc/self/clear_refs", "w") as stream:
        stream.write("5")
    return status_kb("VmRSS")


def status_kb(key: str) -> int:
    with open("/proc/self/status") as stream:
        for line in stream:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def identical(a: Any, b: Any) -> bool:
    """Every column equal bit for bit."""
    if a.colnames != b.colnames:
        return False
    return all(np.asarray(a[c]).tobytes() == np.asarray(b[c]).tobytes() for c in a.colnames)


def main() -> None:
    reexec_with_venv()
    sys.path.insert(0, str(HERE))
    import cli_speed
    from astropy.table import Table

    from lensmc import MeasureConfig, TemplateBank
    from lensmc.pipeline.inputs import load_exposure, load_psf
    from lensmc.pipeline.run import measure_catalogue

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=24, help="galaxies (default 24)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--exposures", type=int, default=4, choices=(1, 2, 3, 4))
    parser.add_argument("--threads", default="1,2", help="comma list (default 1,2)")
    parser.add_argument("--repeats", type=int, default=2, help="rounds of every T")
    parser.add_argument("--fast", action="store_true", help="MAP only")
    parser.add_argument("--json", help="results file")
    args = parser.parse_args()

    directory = cli_speed.OUT / f"sims_n{args.n}_seed{args.seed}"
    cli_speed.simulate(directory, args.n, args.seed)
    files = cli_speed.exposure_files(directory)[:args.exposures]
    cli_speed.write_masks(files, args.seed)
    exposures = [load_exposure(str(f["image"]), weight=str(f["weight"]), mask=str(f["mask"]))
                 for f in files]
    psfs = [load_psf(str(f["psf"])) for f in files]
    truth = Table.read(directory / "truth.fits")
    catalogue = truth[~np.asarray(truth["IS_STAR"], dtype=bool)]["OBJECT_ID", "RA", "DEC"]
    bank = TemplateBank()
    config = MeasureConfig()
    config.map_only = bool(args.fast)

    counts = [int(t) for t in args.threads.split(",")]
    runs: Dict[int, List[Dict[str, float]]] = {t: [] for t in counts}
    reference = None
    load_before = os.getloadavg()
    for round_ in range(args.repeats):
        for t in counts:
            rss = peak_reset()
            t0, c0 = time.perf_counter(), time.process_time()
            rows = measure_catalogue(exposures, psfs, catalogue, measure_config=config,
                                     bank=bank, progress=False, threads=t)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            peak = status_kb("VmHWM") - rss
            if reference is None:
                reference = rows
            same = identical(reference, rows)
            runs[t].append({"wall": wall, "cpu": cpu, "peak_rise_kb": peak, "identical": same,
                            "load": os.getloadavg()[0]})
            print(f"round {round_ + 1}, threads {t}: {wall:.1f} s wall, {cpu:.1f} s CPU, "
                  f"peak +{peak / 1024:.1f} MB, identical {same}", file=sys.stderr, flush=True)

    n = len(catalogue)
    base = float(np.median([r["wall"] for r in runs[counts[0]]]))
    base_peak = runs[counts[0]][0]["peak_rise_kb"]
    print(f"\n{n} objects, {args.exposures} exposure(s), "
          f"{'MAP only' if args.fast else 'default MCMC'}, {args.repeats} round(s)\n")
    print("| threads | wall s (median) | speed-up | CPU s/object | identical rows | "
          "peak rise MB (first round) | MB per extra thread |")
    print("|---|---|---|---|---|---|---|")
    summary = {}
    for t in counts:
        wall = float(np.median([r["wall"] for r in runs[t]]))
        cpu = float(np.median([r["cpu"] for r in runs[t]]))
        peak = runs[t][0]["peak_rise_kb"]
        extra = (peak - base_peak) / 1024 / (t - counts[0]) if t != counts[0] else float("nan")
        same = all(r["identical"] for r in runs[t])
        summary[t] = {"wall": wall, "speedup": base / wall, "cpu_per_object": cpu / n,
                      "identical": same, "peak_rise_mb": peak / 1024,
                      "mb_per_extra_thread": extra}
        print(f"| {t} | {wall:.1f} | {base / wall:.2f} | {cpu / n:.3f} | {same} | "
              f"{peak / 1024:.1f} | {'-' if t == counts[0] else f'{extra:.1f}'} |")
    load_after = os.getloadavg()
    print(f"\nload average before {load_before}, after {load_after}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "summary": summary,
                                               "load_before": load_before,
                                               "load_after": load_after, "objects": n}))


if __name__ == "__main__":
    main()
