"""The ``lensmc`` command line: one subcommand per task.

Each subcommand is registered by an ``add_<name>_parser(subparsers)`` function that
defines its options and sets ``func`` to the function that runs it; :func:`main` only
dispatches. Bad arguments and invalid configurations end the command with exit status 2
and a message naming the setting.

Examples
--------
::

    lensmc simulate --output sims --layout random --galaxies 300 --seed 1
    lensmc simulate --output sims2 --config sims/config.json --clones 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, Optional, Sequence

from . import __version__, interrupts
from .cli_measure import add_measure_parser
from .errors import InvalidArgumentError
from .output_files import OutputWriteError

__all__ = ["main", "build_parser"]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the command line with `argv` (default: ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with interrupts.handlers():
            status: int = args.func(args)
        return status
    except InvalidArgumentError as error:
        print(f"lensmc {args.command}: error: {error}", file=sys.stderr)
        return 2
    except OutputWriteError as error:
        print(f"lensmc {args.command}: error: {error}", file=sys.stderr)
        return 1
    except interrupts.Interrupted as stop:
        how = ("rerun the same command to resume" if getattr(args, "run_dir", None)
               else "nothing was kept (give --run-dir to make a run resumable)")
        print(f"lensmc {args.command}: interrupted ({stop}); {how}", file=sys.stderr)
        return stop.exit_status


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="lensmc", description="Weak-lensing shear measurement by forward modelling.")
    parser.add_argument("--version", action="version", version=f"lensmc {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="command")
    add_simulate_parser(subparsers)
    add_measure_parser(subparsers)
    return parser


def add_simulate_parser(subparsers: "argparse._SubParsersAction[Any]") -> None:
    """``lensmc simulate``: write simulated exposures, PSFs and a truth catalogue.

    Options left out keep the value of ``--config`` (a JSON file as the command writes,
    ``config.json``) or the defaults of :class:`lensmc.simulation.SimulationConfig`.
    """
    p = subparsers.add_parser(
        "simulate", help="simulate Euclid-VIS-like exposures with known shear",
        description="Simulate exposures with a constant shear per patch, rotated clones for "
                    "shape-noise cancellation, a PSF file per patch and a truth catalogue.")
    p.add_argument("--output", required=True, metavar="DIR", help="output directory")
    p.add_argument("--config", metavar="JSON",
                   help="start from this configuration (e.g. a previous run's config.json)")
    p.add_argument("--seed", type=int, help="random seed (default 0, or the --config file's)")
    p.add_argument("--workers", type=int, help="threads (default: CPUs, at most 8)")
    p.add_argument("--patches", type=int, help="independent patches")
    p.add_argument("--layout", choices=("grid", "random"), help="isolated grid or random field")
    p.add_argument("--galaxies", type=int, help="galaxies per patch")
    p.add_argument("--stars", type=int, help="stars per patch (default from the densities)")
    p.add_argument("--density", type=float, help="galaxy density, arcmin^-2 (random layout)")
    p.add_argument("--image-size", type=int, metavar="PIXELS", help="square image side")
    p.add_argument("--exposures", type=int, help="exposures per patch and clone")
    p.add_argument("--dither", choices=("none", "subpixel"), help="dither pattern")
    p.add_argument("--clones", type=int, choices=(1, 2, 4), help="rotated clones per patch")
    p.add_argument("--shear", type=float, metavar="G", help="|g| of each patch's shear")
    p.add_argument("--magnitudes", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help="galaxy magnitude range")
    p.add_argument("--psf", metavar="FILE", help="oversampled PSF FITS image instead of the model")
    p.add_argument("--psf-variation", choices=("constant", "random"),
                   help="model PSF ellipticity: constant or random per patch")
    p.add_argument("--psf-e", type=float, nargs=2, metavar=("E1", "E2"),
                   help="constant model PSF ellipticity")
    p.add_argument("--renderer", choices=("lensmc", "galsim"), help="galaxy renderer")
    p.add_argument("--bulge-sersic", type=float, metavar="N", help="bulge Sersic index")
    p.add_argument("--bulge-ratio", type=float, metavar="R", help="bulge r_h / disc r_e")
    p.set_defaults(func=run_simulate)


#: ``lensmc simulate`` options and the configuration fields they set.
_SIMULATE_OPTIONS = {
    "patches": ("n_patches",),
    "layout": ("layout", "kind"),
    "galaxies": ("layout", "n_galaxies"),
    "stars": ("layout", "n_stars"),
    "density": ("layout", "galaxy_density"),
    "image_size": ("layout", "image_size"),
    "exposures": ("instrument", "n_exposures"),
    "dither": ("instrument", "dither"),
    "clones": ("shear", "n_clones"),
    "shear": ("shear", "magnitude"),
    "magnitudes": ("population", "galaxy_magnitudes"),
    "psf": ("psf", "file"),
    "psf_variation": ("psf", "variation"),
    "renderer": ("galaxy_model", "renderer"),
    "bulge_sersic": ("galaxy_model", "bulge_sersic_index"),
    "bulge_ratio": ("galaxy_model", "bulge_size_ratio"),
}


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``lensmc simulate`` from parsed arguments; returns the exit status."""
    from .simulation import SimulationConfig, simulate_field

    seed = 0
    config = SimulationConfig()
    if args.config:
        with open(args.config) as stream:
            saved = json.load(stream)
        # A run's config.json holds {"seed", "config"}; a bare configuration is accepted too.
        seed = saved.get("seed", seed) if "config" in saved else seed
        config = SimulationConfig.from_dict(saved.get("config", saved))
    seed = seed if args.seed is None else args.seed
    for option, path in _SIMULATE_OPTIONS.items():
        value = getattr(args, option)
        if value is None:
            continue
        target: Any = config
        for name in path[:-1]:
            target = getattr(target, name)
        setattr(target, path[-1], tuple(value) if isinstance(value, list) else value)
    if args.psf_e is not None:
        config.psf.e1, config.psf.e2 = args.psf_e
    start = time.perf_counter()
    result = simulate_field(config, args.output, seed=seed, workers=args.workers)
    truth = result.truth
    print(f"lensmc simulate: {config.n_patches} patch(es) x {config.shear.n_clones} clone(s) x "
          f"{config.instrument.n_exposures} exposure(s) = {len(result.exposures)} images, "
          f"{int((~truth['IS_STAR']).sum())} galaxies and {int(truth['IS_STAR'].sum())} stars "
          f"in the truth catalogue, in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    print(result.truth_path)
    return 0
