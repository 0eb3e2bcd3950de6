#!/usr/bin/env python3
"""Objects per second with 1 and 2 workers, local and through a ``distributed.LocalCluster``,
on the same input in one run, and the Dask path's overhead per object.

    .venv/bin/python benchmarks/executor_scaling.py [--galaxies 400] [--json out.json]

The input is a simulated grid field (one exposure, read by windows from its file) measured
MAP only in 10" tiles (`--tile-size`). Cases: in this process (1 worker), a local pool of 2 processes, a
LocalCluster of 1 and of 2 single-threaded worker processes. Every case must give the
same catalogue (checked). The wall time of a case includes sending the inputs and the
tiles but not starting the pool or the cluster (started before the clock, as a long-lived
cluster is). Dask overhead per object = (wall with 1 Dask worker - wall in this process) /
objects, also as a fraction of the measuring time per object. Goals: 2 workers at least
1.8x one, Dask overhead below 5 %. On a machine shared with other work the figures move.
Each worker builds its template bank and PSF convolvers once (a few seconds), which the
in-process case has already: with few objects that fixed start dominates (40 objects:
in-process 2.4 s, every other case 5-7 s), so the goals need hundreds of objects.
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--galaxies", type=int, default=400)
    parser.add_argument("--tile-size", type=float, default=10.0,
                        help="sky tile side, arcsec (default 10; Dask's cost is per tile)")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()

    import distributed

    from lensmc import MeasureConfig, TemplateBank
    from lensmc.pipeline import PipelineConfig, load_psf, measure_catalogue, open_exposure_file
    from lensmc.simulation import SimulationConfig, simulate_field

    config = SimulationConfig()
    config.layout.kind = "grid"
    config.layout.n_galaxies = args.galaxies
    config.layout.n_stars = 0
    config.instrument.n_exposures = 1
    config.instrument.dither = "none"
    config.shear.n_clones = 1
    fit = MeasureConfig()
    fit.map_only = True
    pipeline = PipelineConfig(tile_size=args.tile_size)
    bank = TemplateBank()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_field(config, tmp, seed=2)
        files = sim.exposures[0]
        exposures = open_exposure_file(files.image, weight=files.weight)
        psfs = [load_psf(files.psf)]
        catalogue = sim.truth["OBJECT_ID", "RA", "DEC"]
        n = len(catalogue)

        def timed(name, **kwargs):
            start = time.perf_counter()
            table = measure_catalogue(exposures, psfs, catalogue, measure_config=fit,
                                      config=pipeline, bank=bank, progress=False, **kwargs)
            seconds = time.perf_counter() - start
            results[name] = {"seconds": seconds, "objects_per_second": n / seconds}
            print(f"{name:24s} {seconds:7.2f} s  {n / seconds:7.2f} objects/s", flush=True)
            return table

        reference = timed("in-process, 1 worker")
        tables = [timed("local pool, 2 workers", workers=2)]
        for workers in (1, 2):
            with distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                          processes=True, dashboard_address=":0") as cluster, \
                    distributed.Client(cluster, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=120)
                tables.append(timed(f"LocalCluster, {workers} worker(s)", client=client))
        for table in tables:
            for name in reference.colnames:
                a, b = np.asarray(reference[name]), np.asarray(table[name])
                assert a.tobytes() == b.tobytes(), f"catalogues differ in {name}"
    one = results["in-process, 1 worker"]["seconds"]
    summary = {
        "objects": n,
        "speedup_local_2": one / results["local pool, 2 workers"]["seconds"],
        "speedup_dask_2": results["LocalCluster, 1 worker(s)"]["seconds"]
        / results["LocalCluster, 2 worker(s)"]["seconds"],
        "dask_overhead_per_object_s": (results["LocalCluster, 1 worker(s)"]["seconds"] - one) / n,
    }
    summary["dask_overhead_fraction"] = summary["dask_overhead_per_object_s"] / (one / n)
    print(f"speed-up with 2 workers: local {summary['speedup_local_2']:.2f}x, Dask "
          f"{summary['speedup_dask_2']:.2f}x (goal >= 1.8x); Dask overhead "
          f"{1e3 * summary['dask_overhead_per_object_s']:.1f} ms per object = "
          f"{100 * summary['dask_overhead_fraction']:.1f} % of the measuring time (goal < 5 %)")
    if args.json:
        Path(args.json).write_text(json.dumps({"cases": results, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
