"""Start-up cost of the local executors: a pool of 2 processes against a 2-worker LocalCluster.

Run with the repository's ``.venv`` interpreter::

    .venv/bin/python benchmarks/executor_startup.py [--repeat 3]

Each line is the wall time from nothing to the results of 4 trivial tasks on workers that
have imported ``lensmc.pipeline`` (what a catalogue run's workers need before their first
group), and back to nothing. The default local path of ``measure_catalogue(workers=N)``
(the process pool, started with "forkserver" where there is one) was chosen from these
figures. A benchmark, not a test: the numbers depend on the machine and its load.
"""

import argparse
import concurrent.futures
import multiprocessing
import time


def _import_pipeline():
    import lensmc.pipeline  # noqa: F401


def _echo(x):
    _import_pipeline()
    return x


def pool(method, repeat):
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload(["lensmc.pipeline"])
    for k in range(repeat):
        start = time.perf_counter()
        with concurrent.futures.ProcessPoolExecutor(2, mp_context=context,
                                                    initializer=_import_pipeline) as p:
            list(p.map(_echo, range(4)))
        print(f"process pool ({method}), 2 workers, run {k + 1}: "
              f"{time.perf_counter() - start:.2f} s", flush=True)


def local_cluster(repeat):
    from distributed import Client, LocalCluster

    for k in range(repeat):
        start = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            client.gather(client.map(_echo, range(4)))
        print(f"LocalCluster, 2 worker processes, run {k + 1}: "
              f"{time.perf_counter() - start:.2f} s", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    _import_pipeline()
    for method in ("spawn", "forkserver"):
        if method in multiprocessing.get_all_start_methods():
            pool(method, args.repeat)
    local_cluster(args.repeat)


if __name__ == "__main__":
    main()
