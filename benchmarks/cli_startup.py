"""Where the CPU of one short ``lensmc measure`` goes: imports, inputs, detection, the
template bank, the fit, the catalogue.

Run with the repository's ``.venv`` (it measures the lensmc installed there)::

    .venv/bin/python benchmarks/cli_startup.py [--repeat 3]

It uses ``cli_speed.py``'s simulation (``build/bench-cli/sims_n60_seed1``, made on first use:
4 dithered 1040 px exposures with bad-pixel masks) and, for 1 and for 4 exposures, runs
``lensmc measure --fast --workers 1 --threads 1`` on a catalogue of one galaxy in a new
process per repeat, the command wrapped so that the CPU time (``process_time``) of each
stage is added up: the imports of ``lensmc.cli`` and ``lensmc.pipeline``, ``load_exposure``,
``load_psf_model``, ``detect`` (SEP on the coadd; the catalogue is given, the segmentation
is not), ``with_segmentation`` (the segmentation remapped to each exposure), the
``TemplateBank``, the group task (stamps, PSF convolvers, background, the fit itself),
the rest of ``measure_catalogue`` and ``write_catalogue``. The whole command's user + sys
CPU (from ``os.wait4``) is reported too; medians over the repeats. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VENV_PYTHON = ROOT / ".venv" / "bin" / "python"

# The wrapper run in the measuring process: stage timers around the pipeline's functions,
# then the command line itself; the totals go to the file named by argv[1] as JSON.
WRAPPER = r'''
import functools, importlib, json, sys, time
out = sys.argv[1]
acc = {}
def add(key, t):
    acc[key] = acc.get(key, 0.0) + time.process_time() - t
t = time.process_time()
import lensmc.cli, lensmc.pipeline
add("imports", t)
def wrap(module, name, key, also=()):
    mod = importlib.import_module(module)
    f = getattr(mod, name)
    @functools.wraps(f)
    def g(*a, **k):
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            add(key, t)
    for m in (module,) + tuple(also):
        setattr(importlib.import_module(m), name, g)
wrap("lensmc.pipeline", "load_exposure", "load_exposure")
wrap("lensmc.pipeline.psf_models", "load_psf_model", "load_psf_model")
wrap("lensmc.pipeline.detection", "detect", "detect")
wrap("lensmc.pipeline.detection", "with_segmentation", "with_segmentation")
wrap("lensmc.rendering", "TemplateBank", "template_bank",
     also=("lensmc.pipeline.run", "lensmc.pipeline.executor"))
wrap("lensmc.pipeline.group_measurement", "measure_group_task", "group_task",
     also=("lensmc.pipeline.executor",))
wrap("lensmc.pipeline", "measure_catalogue", "measure_catalogue")
wrap("lensmc.pipeline", "write_catalogue", "write_catalogue")
try:
    status = lensmc.cli.main(sys.argv[2:])
finally:
    acc["after_interpreter_start"] = time.process_time()
    with open(out, "w") as f:
        json.dump(acc, f)
sys.exit(status)
'''

STAGES = [("imports", "imports (lensmc.cli, lensmc.pipeline)"),
          ("load_exposure", "load_exposure (image, weight, mask)"),
          ("load_psf_model", "load_psf_model"),
          ("detect", "detect (coadd + SEP)"),
          ("with_segmentation", "with_segmentation (remap to each exposure)"),
          ("template_bank", "TemplateBank"),
          ("group_task", "group task (stamps, PSF, background, the fit)"),
          ("measure_catalogue_rest", "measure_catalogue, the rest"),
          ("write_catalogue", "write_catalogue"),
          ("after_interpreter_start", "CPU after the interpreter started"),
          ("command", "whole command, user + sys")]


def reexec_with_venv() -> None:
    """Run under the repository's .venv whatever started us."""
    if VENV_PYTHON.exists() and Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        os.execv(str(VENV_PYTHON), [str(VENV_PYTHON), *sys.argv])


def inputs() -> Path:
    """cli_speed.py's simulation and masks, and a one-galaxy catalogue."""
    sys.path.insert(0, str(HERE))
    import cli_speed
    from astropy.table import Table

    directory = cli_speed.OUT / "sims_n60_seed1"
    cli_speed.simulate(directory, 60, 1)
    files = cli_speed.exposure_files(directory)
    if not all(f["mask"].exists() for f in files):
        cli_speed.write_masks(files, 1)
    catalogue = directory / "startup_catalogue.fits"
    if not catalogue.exists():
        truth = Table.read(directory / "truth.fits")
        truth = truth[~truth["IS_STAR"].astype(bool)][:1]
        Table({"OBJECT_ID": truth["OBJECT_ID"].astype("int64"), "RA": truth["RA"],
               "DEC": truth["DEC"]}).write(catalogue)
    return directory


def run_once(directory: Path, exposures: int, work: Path) -> Dict[str, float]:
    """One ``lensmc measure --fast`` of the one-galaxy catalogue; CPU seconds per stage."""
    import cli_speed

    files = cli_speed.exposure_files(directory)[:exposures]
    args = ["measure"]
    for f in files:
        args += ["--image", str(f["image"]), "--weight", str(f["weight"]),
                 "--mask", str(f["mask"])]
    output = work / f"startup_{exposures}.fits"
    if output.exists():
        output.unlink()
    args += ["--psf", str(files[0]["psf"]), "--catalog",
             str(directory / "startup_catalogue.fits"), "--output", str(output),
             "--workers", "1", "--threads", "1", "--fast", "--no-progress", "--seed", "1"]
    stages = work / "stages.json"
    process = subprocess.Popen([sys.executable, "-c", WRAPPER, str(stages)] + args,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    if status != 0:
        raise RuntimeError(f"lensmc measure failed (status {status})")
    result = json.loads(stages.read_text())
    result["measure_catalogue_rest"] = (result["measure_catalogue"] - result["group_task"]
                                        - result["template_bank"])
    result["command"] = usage.ru_utime + usage.ru_stime
    return result


def main() -> None:
    reexec_with_venv()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    directory = inputs()
    work = directory / "startup_runs"
    work.mkdir(exist_ok=True)
    runs: Dict[int, List[Dict[str, float]]] = {1: [], 4: []}
    for _ in range(args.repeat):
        for n in runs:  # alternate, so that the load falls on both alike
            runs[n].append(run_once(directory, n, work))
    print("| stage | 1 exposure | 4 exposures |")
    print("|---|---|---|")
    for key, label in STAGES:
        cells = [f"{statistics.median(r[key] for r in runs[n]):.3f}" for n in runs]
        print(f"| {label} | {cells[0]} | {cells[1]} |")
    print(f"\nCPU seconds, median of {args.repeat}; load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
