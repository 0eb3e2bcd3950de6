#!/usr/bin/env python3
"""Render speed, ours against the published LensMC, in one run.

Builds and installs our C++ library into ``build/bench-prefix``, builds the standalone
benchmark project in ``benchmarks/`` against that install (as a downstream user would),
runs it, times the published package with ``benchmarks/published_render_timing.py`` in its
own venv, times our Python-level ``GalaxyRenderer.render`` from the repository's ``.venv``,
and prints a markdown table::

    python3 benchmarks/render_speed.py [--skip-python] [--skip-published] [--json out.json]

Plain python3, no third-party modules: the numpy/scipy parts run in child processes under
the interpreters that have them. See benchmarks/README.md.
"""

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUILD = ROOT / "build"
PREFIX = BUILD / "bench-prefix"
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"
PUBLISHED_PYTHON = ROOT / "benchmarks" / ".venv-published" / "bin" / "python"
JOBS = str(os.cpu_count() or 2)


def run(command, capture=False, env=None):
    """Run a command from the repository root; fail loudly.

    Parameters
    ----------
    command : list of str or Path
        The command and its arguments.
    capture : bool
        Return stdout instead of letting it through (build logs go to stderr either way).
    env : dict, optional
        Environment of the child.

    Returns
    -------
    str or None
        The child's stdout when `capture` is true.
    """
    command = [str(c) for c in command]
    print("+ " + " ".join(command), file=sys.stderr, flush=True)
    result = subprocess.run(command, cwd=ROOT, env=env, check=True, text=True,
                            stdout=subprocess.PIPE if capture else sys.stderr)
    return result.stdout if capture else None


def last_json_line(text):
    """The JSON object printed on the last non-empty line of `text`."""
    return json.loads([line for line in text.splitlines() if line.strip()][-1])


def ours_cpp():
    """Install the library, build the benchmark against the install, run it; its JSON."""
    lib_build = BUILD / "bench-lib"
    run(["cmake", "-S", ROOT, "-B", lib_build, "-DCMAKE_BUILD_TYPE=Release",
         "-DLENSMC_BUILD_TESTS=OFF"])
    run(["cmake", "--build", lib_build, "-j", JOBS])
    run(["cmake", "--install", lib_build, "--prefix", PREFIX])
    bench_build = BUILD / "bench-render"
    run(["cmake", "-S", ROOT / "benchmarks", "-B", bench_build, "-DCMAKE_BUILD_TYPE=Release",
         f"-DCMAKE_PREFIX_PATH={PREFIX}"])
    run(["cmake", "--build", bench_build, "-j", JOBS])
    return last_json_line(run([bench_build / "render_benchmark"], capture=True))


def staged_python_package():
    """Build the extension from the current sources for the .venv's Python; stage the package.

    The .venv's installed ``lensmc`` may predate the sources (it is rebuilt only by
    ``make install``), so the package is staged in ``build/bench-python/stage`` instead and
    put first on ``PYTHONPATH``; the .venv itself is left untouched.

    Returns
    -------
    Path
        Directory to prepend to ``PYTHONPATH``.
    """
    build = BUILD / "bench-python"
    pybind11_dir = run([VENV_PYTHON, "-m", "pybind11", "--cmakedir"], capture=True).strip()
    run(["cmake", "-S", ROOT, "-B", build, "-DCMAKE_BUILD_TYPE=Release",
         "-DLENSMC_BUILD_PYTHON=ON", "-DLENSMC_SHARED=OFF", "-DLENSMC_BUILD_TESTS=OFF",
         f"-DPython_EXECUTABLE={VENV_PYTHON}", f"-Dpybind11_DIR={pybind11_dir}"])
    run(["cmake", "--build", build, "-j", JOBS, "--target", "_core"])
    stage = build / "stage"
    package = stage / "lensmc"
    shutil.rmtree(package, ignore_errors=True)
    shutil.copytree(ROOT / "python" / "lensmc", package,
                    ignore=shutil.ignore_patterns("__pycache__"))
    for module in (build / "python" / "bindings").glob("_core*.so"):
        shutil.copy2(module, package)
    return stage


def ours_python(sizes):
    """Time our Python-level render (disc) under the .venv's interpreter; its JSON."""
    env = dict(os.environ, PYTHONPATH=str(staged_python_package()))
    out = run([VENV_PYTHON, __file__, "--python-child", ",".join(map(str, sizes))],
              capture=True, env=env)
    return last_json_line(out)


def published():
    """Time the published LensMC's disc render in its own venv; its JSON."""
    if not PUBLISHED_PYTHON.exists():
        run(["bash", ROOT / "benchmarks" / "setup_published_venv.sh"])
    return last_json_line(run([PUBLISHED_PYTHON, ROOT / "benchmarks" /
                               "published_render_timing.py"], capture=True))


def python_child(sizes, repeat_seconds=0.1, repeats=7):
    """Child mode (numpy, scipy, lensmc importable): time ``GalaxyRenderer.render``.

    Uses the same PSF and galaxy as render_benchmark.cpp: an odd-sized (3N + 1) sheared
    Airy image, disc e = (0.3, 0.1), r_e = 0.15", parameters varied slightly every call.

    Parameters
    ----------
    sizes : list of int
        Stamp sizes in native pixels.
    repeat_seconds : float
        Target duration of one timed repeat.
    repeats : int
        Timed repeats per size; the median is reported.
    """
    import numpy as np
    from scipy.special import j1

    import lensmc

    oversampling, scale, g1, g2 = 3, 0.1, 0.04, 0.02
    lam_over_d = np.degrees(800e-9 / 1.2) * 3600.0
    bank = lensmc.TemplateBank()
    k = np.arange(257)
    params = np.column_stack([0.3 + 0.01 * np.sin(k), 0.1 + 0.01 * np.cos(k),
                              0.15 * (1 + 0.02 * np.sin(1.7 * k)),
                              0.013 + 0.002 * np.sin(2.3 * k), -0.021 + 0.002 * np.cos(2.9 * k)])
    params = [tuple(map(float, p)) for p in params]
    ms = []
    for n in sizes:
        size = oversampling * n + 1
        c = (np.arange(size) - 0.5 * (size - 1)) * scale / oversampling
        x, y = c[None, :], c[:, None]
        norm = 1.0 / np.sqrt(1.0 - g1 * g1 - g2 * g2)
        v = np.pi * np.hypot(norm * ((1 - g1) * x - g2 * y), norm * (-g2 * x + (1 + g1) * y))
        v /= lam_over_d
        with np.errstate(invalid="ignore", divide="ignore"):
            psf = np.where(v == 0, 1.0, (2 * j1(v) / v) ** 2)
        conv = lensmc.PSFConvolver(psf / psf.sum(), stamp_size=n, oversampling=oversampling)
        renderer = lensmc.GalaxyRenderer(bank, conv, jacobian=[[scale, 0], [0, scale]])
        next_params = itertools.cycle(params).__next__

        def call():
            renderer.render(*next_params(), components="disc")

        t0, warm = time.perf_counter(), 0
        while time.perf_counter() - t0 < 0.05 or warm < 10:
            call()
            warm += 1
        calls = max(10, int(repeat_seconds * warm / (time.perf_counter() - t0)))
        per_call = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(calls):
                call()
            per_call.append((time.perf_counter() - t0) / calls)
        ms.append(round(1e3 * float(np.median(per_call)), 6))
    print(json.dumps({"sizes": sizes, "disc_ms": ms, "lensmc_file": lensmc.__file__,
                      "numpy": np.__version__}))


def table(cpp, py, pub):
    """The markdown table, one row per stamp size."""
    head = ["size", "ours disc ms", "ours bulge+disc ms", "published ms",
            "ratio (published/ours, disc)"]
    if py:
        head.append("ours via Python, disc ms")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    published_ms = dict(zip(pub["sizes"], pub["ms_per_render"])) if pub else {}
    python_ms = dict(zip(py["sizes"], py["disc_ms"])) if py else {}
    for n, disc, both in zip(cpp["sizes"], cpp["disc_ms"], cpp["bulge_disc_ms"]):
        n = int(n)
        theirs = published_ms.get(n)
        row = [str(n), f"{disc:.4f}", f"{both:.4f}",
               f"{theirs:.4f}" if theirs is not None else "–",
               f"{theirs / disc:.1f}×" if theirs is not None else "–"]
        if py:
            row.append(f"{python_ms[n]:.4f}" if n in python_ms else "–")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main():
    """Run every side of the benchmark and print the table (and optionally save JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--skip-python", action="store_true",
                        help="do not time our Python-level render")
    parser.add_argument("--skip-published", action="store_true",
                        help="do not time the published LensMC")
    parser.add_argument("--json", type=Path, help="also write all raw results here")
    parser.add_argument("--python-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.python_child:
        python_child([int(s) for s in args.python_child.split(",")])
        return

    cpp = ours_cpp()
    pub = None if args.skip_published else published()
    py = None if args.skip_python else ours_python([int(n) for n in cpp["sizes"]])
    print(table(cpp, py, pub))
    print()
    print(f"One-time setup (ours): TemplateBank {cpp['template_bank_ms']:.0f} ms; PSFConvolver "
          "first/rebuild ms per size: " + ", ".join(
              f"{int(n)}: {a:.1f}/{b:.1f}" for n, a, b in
              zip(cpp["sizes"], cpp["convolver_first_ms"], cpp["convolver_ms"])) + ".")
    print(f"Render kernel: {cpp['kernel']}; PSF support fraction per size: " +
          ", ".join(f"{f:.2f}" for f in cpp["support_fraction"]) + ".")
    print(f"Load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs.")
    if args.json:
        args.json.write_text(json.dumps({"ours_cpp": cpp, "ours_python": py, "published": pub},
                                        indent=2) + "\n")


if __name__ == "__main__":
    main()
