#!/usr/bin/env python3
"""Objects per second with 1 and 2 workers, local and through a ``distributed.LocalCluster``,
on the same input in one run, and the Dask path's overhead per object.

    .venv/bin/python benchmarks/executor_scaling.py [--galaxies 400] [--tile-size 10]
        [--repeat 2] [--baseline] [--overhead-only] [--json out.json]

The input is a simulated grid field (one exposure, read by windows from its file) measured
MAP only in 10" tiles (`--tile-size`). Cases: in this process (1 worker), a local pool of 2
processes, a LocalCluster of 1 and of 2 single-threaded worker processes. Every case must
give the same catalogue (checked).

The wall time of a case includes sending the inputs and the tiles, and building each
worker's context (template bank, PSF convolvers), but not starting the pool or the cluster
(started before the clock, as a long-lived cluster is, with lensmc imported on its
workers, as the local pool's server process imports it before forking its workers).

Dask overhead per object = (wall with 1 Dask worker - wall in this process) / objects, also
as a fraction of the wall time per object in this process. The two cases run alternately
`--repeat` times on the same cluster, and the median of the differences is reported, so
that a change of the machine's load between them moves the figure less. The CPU-time
overhead per object (CPU seconds of this process, which holds the scheduler, plus the
worker process, against this process alone measuring in-process) moves even less with the
load. Goals: 2 workers at least 1.8x one, Dask overhead below 5 %. Each worker builds its
template bank and PSF convolvers once per run, so the goals need hundreds of objects.
"""

import argparse
import importlib
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--galaxies", type=int, default=400)
    parser.add_argument("--tile-size", type=float, default=10.0,
                        help="sky tile side, arcsec (default 10)")
    parser.add_argument("--repeat", type=int, default=2,
                        help="alternating in-process / 1-worker Dask pairs (default 2)")
    parser.add_argument("--baseline", action="store_true",
                        help="the Dask path as it was before its overhead was cut: one task "
                             "per tile, the workers' profiler left on")
    parser.add_argument("--overhead-only", action="store_true",
                        help="only the in-process / 1-worker Dask pairs (no 2-worker cases)")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    if args.baseline:
        from lensmc.pipeline import dask_executor

        dask_executor.MAX_TASK_OBJECTS = 1
        dask_executor.PAUSE_WORKER_PROFILER = False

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
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_field(config, tmp, seed=2)
        files = sim.exposures[0]
        exposures = open_exposure_file(files.image, weight=files.weight)
        psfs = [load_psf(files.psf)]
        catalogue = sim.truth["OBJECT_ID", "RA", "DEC"]
        n = len(catalogue)
        tables = []

        def timed(name, client=None, **kwargs):
            """Wall and CPU seconds of one case (CPU: this process, plus the client's
            workers' processes)."""
            workers = list(client.scheduler_info()["workers"]) if client else []
            cpu0 = time.process_time() + sum(client.run(time.process_time).values()) \
                if client else time.process_time()
            start = time.perf_counter()
            table = measure_catalogue(exposures, psfs, catalogue, measure_config=fit,
                                      config=pipeline, bank=bank, progress=False,
                                      client=client, **kwargs)
            seconds = time.perf_counter() - start
            cpu = (time.process_time() + sum(client.run(time.process_time).values())
                   if client else time.process_time()) - cpu0
            assert not client or list(client.scheduler_info()["workers"]) == workers
            results.setdefault(name, []).append({"seconds": seconds, "cpu_seconds": cpu})
            print(f"{name:24s} {seconds:7.2f} s  {n / seconds:7.2f} objects/s  "
                  f"(CPU {cpu:6.2f} s)", flush=True)
            tables.append(table)
            return table

        def cluster(workers):
            return distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, dashboard_address=":0")

        with cluster(1) as one, distributed.Client(one, set_as_default=False) as client:
            client.wait_for_workers(1, timeout=120)
            client.run(importlib.import_module, "lensmc.pipeline.dask_executor")
            for _ in range(args.repeat):
                timed("in-process, 1 worker")
                timed("LocalCluster, 1 worker", client=client)
        if not args.overhead_only:
            timed("local pool, 2 workers", workers=2)
            with cluster(2) as two, distributed.Client(two, set_as_default=False) as client:
                client.wait_for_workers(2, timeout=120)
                client.run(importlib.import_module, "lensmc.pipeline.dask_executor")
                timed("LocalCluster, 2 workers", client=client)
        for table in tables[1:]:
            for name in tables[0].colnames:
                a, b = np.asarray(tables[0][name]), np.asarray(table[name])
                assert a.tobytes() == b.tobytes(), f"catalogues differ in {name}"
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    def best(name, key="seconds"):
        return min(r[key] for r in results[name])

    local, dask = results["in-process, 1 worker"], results["LocalCluster, 1 worker"]
    one = statistics.median(r["seconds"] for r in local)
    over = statistics.median(d["seconds"] - r["seconds"] for r, d in zip(local, dask)) / n
    over_cpu = statistics.median(d["cpu_seconds"] - r["cpu_seconds"]
                                 for r, d in zip(local, dask)) / n
    summary = {
        "objects": n,
        "tile_size": args.tile_size,
        "baseline": args.baseline,
        "dask_overhead_per_object_s": over,
        "dask_overhead_fraction": over / (one / n),
        "dask_cpu_overhead_per_object_s": over_cpu,
        "dask_cpu_overhead_fraction": over_cpu / statistics.median(
            r["cpu_seconds"] / n for r in local),
    }
    if not args.overhead_only:
        summary["speedup_local_2"] = (best("in-process, 1 worker")
                                      / best("local pool, 2 workers"))
        summary["speedup_dask_2"] = (best("LocalCluster, 1 worker")
                                     / best("LocalCluster, 2 workers"))
        print(f"speed-up with 2 workers: local {summary['speedup_local_2']:.2f}x, Dask "
              f"{summary['speedup_dask_2']:.2f}x (goal >= 1.8x)")
    print(f"Dask overhead "
          f"{1e3 * over:.1f} ms per object = {100 * summary['dask_overhead_fraction']:.1f} % "
          f"of the measuring time (goal < 5 %); in CPU time "
          f"{1e3 * over_cpu:.1f} ms per object = "
          f"{100 * summary['dask_cpu_overhead_fraction']:.1f} %")
    if args.json:
        Path(args.json).write_text(json.dumps({"cases": results, "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
