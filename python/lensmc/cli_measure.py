"""``lensmc measure``: measure a shear catalogue on survey exposures.

Examples
--------
::

    lensmc measure --image E1.fits --image E2.fits --psf P1.fits --psf P2.fits \\
        --output shear.fits --workers 2 --seed 1
    lensmc measure --image E1.fits --psf P.fits --catalog det.fits --fast --output shear.h5
    lensmc measure --image E1.fits --psf P.fits --output shear.fits --chains \\
        --run-dir shear.run            # run again with the same arguments to resume
    lensmc measure --image E1.fits --psf P.fits --output shear.fits \\
        --scheduler tcp://scheduler-host:8786   # on a running Dask cluster

Without ``--catalog`` the objects are detected with SEP (on the coadd of the exposures by
default) and the detection catalogue can be kept with ``--detections``. With a catalogue
and no ``--segmentation`` maps, SEP still builds a segmentation map to mask neighbours
(``--no-segmentation`` turns that off). Per-exposure options (``--weight``, ``--rms``,
``--mask``, ``--good-mask``, ``--segmentation``) are given once per ``--image``, in the same
order; ``--psf`` once for all or once per image; header overrides (``--zero-point``,
``--gain``, ``--exptime``, ``--bias``, ``--oversampling``) take one value for all or one per
image. The command exits with status 2 for unusable arguments; objects that cannot be
measured get a flag in FIT_FLAGS and a row.

An ``--image`` may be a multi-extension file with one image HDU per detector, each with its
own WCS: its ``--weight``/``--rms``/``--mask``/``--good-mask``/``--segmentation`` files then
have the same HDU layout (matched by EXTNAME, else by order). Its ``--psf`` is a FITS PSF
image file with one PSF for all detectors or one per detector (same matching), a PIFF model
whose chips are the detectors, or ``--psf`` is given once per detector of every image (any
model file: PSFEx, PIFF, grid or image, each in its detector's pixels). Without
``--catalog``, such exposures are detected one detector at a time (each with its own WCS)
and the detections merged into one sky catalogue, an object seen on several detectors or
exposures kept once (:mod:`lensmc.pipeline.detector_detection`); neighbours are masked
only through given segmentation maps. Exposures are read by windows, never whole, when
nothing needs the whole image: a multi-extension image, or a catalogue with
``--segmentation`` maps or ``--no-segmentation``.
"""

import argparse
import sys
import time
from pathlib import Path

from .errors import InvalidArgumentError
from .output_files import OutputWriteError

__all__ = ["add_measure_parser", "run_measure"]

#: The template models of ``--model-preset`` (lensmc.MODEL_PRESETS, spelt out so that
#: building the parser imports nothing heavy).
_MODEL_PRESETS = ("default", "paper", "long_disc")
_SAMPLERS = ("tempered_metropolis", "affine_ensemble", "parallel_tempering", "laplace_importance")


def add_measure_parser(subparsers):
    """Register ``lensmc measure``."""
    p = subparsers.add_parser(
        "measure", help="measure a shear catalogue on survey exposures",
        description="Measure galaxy shapes on one or more exposures: detect (or read a "
                    "catalogue), group neighbours, fit PSF-convolved bulge+disc models "
                    "jointly over the exposures, and write a FITS (or HDF5) catalogue.")
    inputs = p.add_argument_group("inputs")
    inputs.add_argument("--image", action="append", required=True, metavar="FITS",
                        help="exposure (repeat for several), one image or a multi-extension "
                             "file of detectors; header: GAIN, EXPTIME, ZP/MAGZP/MAGZERO, "
                             "BIAS, and the WCS")
    inputs.add_argument("--psf", action="append", required=True, metavar="FITS",
                        help="PSF: an oversampled FITS image (header OVERSAMP, optional "
                             "PSFCX/PSFCY), a FITS PSF grid, a PSFEx .psf or a PIFF file "
                             "(the type is read from the file); once for all exposures, "
                             "once per --image, or once per detector of every --image; a "
                             "multi-extension PSF image or a multi-chip PIFF file follows "
                             "a multi-extension --image's detectors")
    inputs.add_argument("--weight", action="append", metavar="FITS",
                        help="inverse-variance map (ADU^-2) per --image")
    inputs.add_argument("--rms", action="append", metavar="FITS",
                        help="noise rms map (ADU) per --image, instead of --weight")
    inputs.add_argument("--mask", action="append", metavar="FITS",
                        help="bad-pixel map (non-zero = bad) per --image")
    inputs.add_argument("--good-mask", action="append", metavar="FITS",
                        help="good-pixel map (non-zero = good) per --image")
    inputs.add_argument("--segmentation", action="append", metavar="FITS",
                        help="segmentation map (integer, 0 = background) per --image")
    inputs.add_argument("--catalog", "--catalogue", dest="catalog", metavar="FITS",
                        help="detection catalogue: OBJECT_ID and RA/DEC (deg) or X/Y "
                             "(0-based pixels of the first image); default: detect with SEP")
    header = p.add_argument_group("header overrides (one value, or one per --image)")
    header.add_argument("--zero-point", type=float, nargs="+", metavar="ZP")
    header.add_argument("--gain", type=float, nargs="+", metavar="G", help="e-/ADU")
    header.add_argument("--exptime", type=float, nargs="+", metavar="S", help="seconds")
    header.add_argument("--bias", type=float, nargs="+", metavar="ADU")
    header.add_argument("--oversampling", type=int, nargs="+", metavar="N",
                        help="PSF oversampling, one per --psf or one for all (images and "
                             "grids: overrides OVERSAMP; PSFEx/PIFF: the resampled output, "
                             "default 3)")
    detect = p.add_argument_group("detection (without --catalog)")
    detect.add_argument("--detect-threshold", type=float, metavar="SIGMA",
                        help="SEP threshold in background rms (default 1.5)")
    detect.add_argument("--detect-min-area", type=int, metavar="PIXELS",
                        help="SEP minimum area (default 5)")
    detect.add_argument("--deblend-cont", type=float, metavar="C",
                        help="SEP deblending contrast (default 0.005)")
    detect.add_argument("--detect-on", choices=("coadd", "first"),
                        help="detect on the coadd of the exposures (default) or the first")
    detect.add_argument("--detections", metavar="FITS", help="also write the detections here")
    detect.add_argument("--no-segmentation", action="store_true",
                        help="with --catalog and no --segmentation: do not build a SEP "
                             "segmentation map (neighbours are then not masked)")
    fit = p.add_argument_group("measurement")
    fit.add_argument("--fast", action="store_true", help="MAP only: no MCMC")
    fit.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    fit.add_argument("--burn-in", type=int, metavar="N", help="MCMC burn-in steps (500)")
    fit.add_argument("--samples", type=int, metavar="N", help="MCMC kept samples (200)")
    fit.add_argument("--sampler", choices=_SAMPLERS, help="MCMC algorithm")
    fit.add_argument("--gradient-optimiser", choices=("none", "lbfgs", "tnewton", "slsqp"),
                     help="gradient algorithm of the pre-optimisation (default none: the "
                          "paper's derivative-free path)")
    fit.add_argument("--r-friend", type=float, metavar="ARCSEC",
                     help="friend-of-friend linking length (default 1)")
    fit.add_argument("--max-group-size", type=int, metavar="N",
                     help="larger groups are measured object by object, flagged (default 5)")
    fit.add_argument("--grouping", choices=("fof", "footprint"),
                     help="fof (default): friend-of-friend groups at --r-friend; footprint: "
                          "also merge groups whose light footprints overlap")
    fit.add_argument("--mask-footprints", action="store_true",
                     help="mask other objects' light footprints as well as their segments")
    fit.add_argument("--no-background-refit", action="store_true",
                     help="skip the second fit with the fitted model's light taken out of "
                          "the local background (faster; biases m by about +1.5e-3)")
    fit.add_argument("--noise", choices=("background", "weight"),
                     help="pixel weights from the local background (default) or the maps")
    fit.add_argument("--star-size-cut", type=float, metavar="ARCSEC",
                     help="zero shear weight unless RE_CIRC, the shear-invariant "
                          "sqrt(ab) size, exceeds this (default 0.15)")
    fit.add_argument("--model-preset", choices=_MODEL_PRESETS, default="default",
                     help="galaxy model of the fit: default or paper (the paper's: disc cut "
                          "at 4.5 r_e, n=1 bulge of 0.15 r_e cut at 4.5 r_h; the same today), "
                          "or long_disc (disc cut at 8 r_e: less model bias on untruncated "
                          "discs, see benchmarks/README.md)")
    fit.add_argument("--calibrate", choices=("none", "metacal", "self"), default="none",
                     help="metacal: also measure each object's metacalibration response "
                          "(METACAL_* columns; about 5x the fit's cost; needs GalSim); "
                          "self: remove each object's noise bias, measured on noise "
                          "realisations of its own fitted model (SELFCAL_* columns)")
    fit.add_argument("--selfcal-realisations", type=int, metavar="K",
                     help="noise realisations per group for --calibrate self (default: "
                          "PipelineConfig's, 8; each costs one MAP fit of the group)")
    out = p.add_argument_group("output and running")
    out.add_argument("--output", required=True, metavar="FILE",
                     help="catalogue: FITS binary table, or HDF5 for .h5/.hdf5")
    out.add_argument("--format", choices=("fits", "hdf5"), help="override the extension")
    out.add_argument("--chains", action="store_true",
                     help="keep the MCMC chains in a second table (FITS HDU CHAINS)")
    out.add_argument("--workers", type=int, default=1,
                     help="local processes (default 1; results do not depend on it)")
    out.add_argument("--threads", type=int, default=1,
                     help="threads of one process, sharing the inputs (default 1; not with "
                          "--workers or --scheduler; results do not depend on it)")
    out.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                     help="run the groups on this running dask.distributed scheduler "
                          "(started with `dask scheduler` and `dask worker`, or dask-jobqueue)")
    out.add_argument("--tile-size", type=float, metavar="ARCSEC",
                     help="side of the sky tiles sent to the workers (default 60; results "
                          "do not depend on it)")
    out.add_argument("--run-dir", metavar="DIR",
                     help="write each finished sky tile to this directory (a file per tile "
                          "and a manifest) and resume from it: the same command run again "
                          "skips the finished tiles")
    out.add_argument("--checkpoint", metavar="FILE", help=argparse.SUPPRESS)
    out.add_argument("--overwrite", action="store_true",
                     help="replace --output (and --detections) if they exist")
    out.add_argument("--no-progress", action="store_true", help="no progress bar")
    out.add_argument("--log-file", metavar="FILE",
                     help="append one JSON line per finished sky tile (objects, flags, "
                          "workers, times) and the run summary to FILE")
    p.set_defaults(func=run_measure)


def _per_image(values, n, option, per="--image"):
    """One value per image (or PSF) from None, one value or n values."""
    if values is None:
        return [None] * n
    if len(values) == 1:
        return list(values) * n
    if len(values) != n:
        raise InvalidArgumentError(f"{option}: give one value or one per {per} ({n}), got "
                                   f"{len(values)}")
    return list(values)


def _files_per_image(values, n, option):
    if values is None:
        return [None] * n
    if len(values) != n:
        raise InvalidArgumentError(f"{option}: give one per --image ({n}), got {len(values)}")
    from .pipeline.fits_files import check_input_file

    for path in values:
        check_input_file(path, option)
    return list(values)


def _check_outputs(args):
    """Refuse, before any work, outputs that are inputs, unwritable or (without
    --overwrite) existing, and a run directory that cannot be one."""
    from .output_files import check_output_path, optional_paths

    inputs = (optional_paths("--image", args.image) + optional_paths("--psf", args.psf)
              + optional_paths("--catalog", [args.catalog])
              + [pair for option in ("weight", "rms", "mask", "good_mask", "segmentation")
                 for pair in optional_paths("--" + option.replace("_", "-"),
                                            getattr(args, option))])
    if args.checkpoint:
        raise InvalidArgumentError("--checkpoint: replaced by --run-dir DIR (a directory with "
                                   "a file per finished sky tile and a manifest); a "
                                   "checkpoint file of an older lensmc cannot be resumed")
    if args.run_dir:
        _check_run_dir(args.run_dir, inputs + [("--output", args.output),
                                               ("--detections", args.detections)])
    check_output_path(args.output, "--output", inputs, args.overwrite)
    if args.detections:
        check_output_path(args.detections, "--detections",
                          inputs + [("--output", args.output)], args.overwrite)


def _check_run_dir(path, inputs):
    from .output_files import same_file

    for option, other in inputs:
        if other is not None and same_file(path, other):
            raise InvalidArgumentError(f"--run-dir: {path} is also the {option} file")
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise InvalidArgumentError(f"--run-dir: {path} is not a directory")
    if not target.absolute().parent.is_dir():
        raise InvalidArgumentError(f"--run-dir: directory {target.absolute().parent} "
                                   f"does not exist")


def run_measure(args):
    """Run ``lensmc measure`` from parsed arguments; returns the exit status."""
    from .measure import GradientAlgorithm, MeasureConfig, SamplerKind
    from .pipeline import DetectionConfig, PipelineConfig
    from .pipeline.catalogue import catalogue_format
    from .pipeline.fits_files import check_input_file

    n = len(args.image)
    for option, paths in (("--image", args.image), ("--psf", args.psf)):
        for path in paths:
            check_input_file(path, option)
    if len(args.psf) not in (1, n):
        from .pipeline.detectors import detector_count

        detectors = sum(detector_count(path) for path in args.image)
        if len(args.psf) != detectors:
            raise InvalidArgumentError(f"--psf: give one for all exposures, one per --image "
                                       f"({n}) or one per detector ({detectors}), got "
                                       f"{len(args.psf)}")
    if args.catalog:
        check_input_file(args.catalog, "--catalog")
    if args.workers < 1:
        raise InvalidArgumentError("--workers: must be at least 1")
    if args.threads < 1:
        raise InvalidArgumentError("--threads: must be at least 1")
    if args.threads != 1 and (args.workers != 1 or args.scheduler):
        raise InvalidArgumentError("--threads: not with --workers or --scheduler")
    if args.scheduler and args.workers != 1:
        raise InvalidArgumentError("--workers: not with --scheduler (the cluster has the "
                                   "workers)")
    if args.seed < 0:
        raise InvalidArgumentError("--seed: must be non-negative")
    format = catalogue_format(args.output, args.format)
    if format == "hdf5":
        try:
            import h5py  # noqa: F401
        except ImportError:
            raise InvalidArgumentError("--output: HDF5 needs the h5py package "
                                       "(pip install h5py)") from None
    _check_outputs(args)
    weights = _files_per_image(args.weight, n, "--weight")
    rms = _files_per_image(args.rms, n, "--rms")
    masks = _files_per_image(args.mask, n, "--mask")
    good = _files_per_image(args.good_mask, n, "--good-mask")
    segmentations = _files_per_image(args.segmentation, n, "--segmentation")
    zero_points = _per_image(args.zero_point, n, "--zero-point")
    gains = _per_image(args.gain, n, "--gain")
    times = _per_image(args.exptime, n, "--exptime")
    biases = _per_image(args.bias, n, "--bias")
    oversampling = _per_image(args.oversampling, len(args.psf), "--oversampling", "--psf")
    if args.noise == "weight" and args.weight is None and args.rms is None:
        raise InvalidArgumentError("--noise weight: needs --weight or --rms maps")

    measure_config = MeasureConfig()
    measure_config.seed = args.seed
    measure_config.map_only = args.fast
    if args.burn_in is not None:
        measure_config.sampler.burn_in = args.burn_in
    if args.samples is not None:
        measure_config.sampler.samples = args.samples
    if args.sampler is not None:
        measure_config.sampler.kind = SamplerKind.__members__[args.sampler]
    if args.gradient_optimiser is not None:
        measure_config.optimiser.gradient_algorithm = \
            GradientAlgorithm.__members__[args.gradient_optimiser]
    if args.star_size_cut is not None:
        measure_config.star_size_cut = args.star_size_cut
    try:
        measure_config.validate()
    except InvalidArgumentError as error:
        raise InvalidArgumentError(f"measurement settings: {error}") from None
    config = PipelineConfig()
    for option, name in (("r_friend", "r_friend"), ("max_group_size", "max_group_size"),
                         ("noise", "noise"), ("tile_size", "tile_size"),
                         ("grouping", "grouping")):
        if getattr(args, option) is not None:
            setattr(config, name, getattr(args, option))
    config.calibrate = None if args.calibrate == "none" else args.calibrate
    if args.selfcal_realisations is not None:
        config.selfcal_realisations = args.selfcal_realisations
    config.mask_footprints = args.mask_footprints
    config.background_refit = not args.no_background_refit
    config.validate()
    detection = DetectionConfig()
    for option, name in (("detect_threshold", "threshold"), ("detect_min_area", "min_area"),
                         ("deblend_cont", "deblend_cont"), ("detect_on", "image")):
        if getattr(args, option) is not None:
            setattr(detection, name, getattr(args, option))
    detection.validate()
    if args.chains and args.fast:
        raise InvalidArgumentError("--chains: there are no chains with --fast (MAP only)")

    handler = _log_handler(args.log_file) if args.log_file else None
    # Before reading any pixels, so that an unreachable scheduler fails fast.
    try:
        client = _connect(args.scheduler) if args.scheduler else None
    except BaseException:
        _close_log(handler)
        raise
    try:
        return _load_and_measure(args, format, measure_config, config, detection, client,
                                 dict(weights=weights, rms=rms, masks=masks, good=good,
                                      segmentations=segmentations, zero_points=zero_points,
                                      gains=gains, times=times, biases=biases,
                                      oversampling=oversampling))
    finally:
        if client is not None:
            client.close()
        _close_log(handler)


def _log_handler(path):
    """A handler writing the run's tile records and summary to `path`, one JSON object
    per line (the records' messages are JSON already; the summary is wrapped)."""
    import json
    import logging

    from .output_files import check_output_path

    # A log is appended to, so an existing one is fine.
    check_output_path(path, "--log-file", overwrite=True)

    class _JsonLines(logging.Formatter):
        def format(self, record):
            message = record.getMessage()
            if record.name == "lensmc.tiles":
                return message
            return json.dumps({"event": "summary", "message": message})

    try:
        handler = logging.FileHandler(path, encoding="utf-8")
    except OSError as error:
        raise InvalidArgumentError(f"--log-file: {path} cannot be written "
                                   f"({error.strerror})") from None
    handler.setFormatter(_JsonLines())
    handler.setLevel(logging.INFO)
    handler.previous_levels = {}
    for name in ("lensmc.tiles", "lensmc.pipeline.run"):
        logger = logging.getLogger(name)
        handler.previous_levels[name] = logger.level
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    return handler


def _close_log(handler):
    import logging

    if handler is None:
        return
    for name, level in handler.previous_levels.items():
        logging.getLogger(name).removeHandler(handler)
        logging.getLogger(name).setLevel(level)
    handler.close()


def _connect(address):
    from .pipeline.executor import connect

    try:
        return connect(address)
    except InvalidArgumentError as error:
        raise InvalidArgumentError(f"--{error}") from None


def _load_and_measure(args, format, measure_config, config, detection, client, per_image):
    """Read the inputs, detect if needed, measure and write; returns the exit status.

    `per_image` holds the per-image file and header options, one list each."""
    from .pipeline import detect_and_segment, load_exposure
    from .pipeline.psf_models import load_psf_model
    from .pipeline.detection import detect as sep_detect
    from .pipeline.detection import with_segmentation
    from .pipeline.detectors import detector_count

    n, p = len(args.image), per_image
    start = time.perf_counter()
    # Read by windows (never whole) unless a whole-image step needs the pixels: SEP
    # detection, or SEP segmentation of a given catalogue.
    given_segmentation = all(s is not None for s in p["segmentations"])
    if any(detector_count(path) > 1 for path in args.image) or (
            args.catalog and (args.no_segmentation or given_segmentation)):
        return _measure_detectors(args, format, measure_config, config, detection, client, p,
                                  start)
    exposures = [load_exposure(args.image[k], weight=p["weights"][k], rms=p["rms"][k],
                               mask=p["masks"][k], good_mask=p["good"][k],
                               segmentation=p["segmentations"][k], gain=p["gains"][k],
                               exposure_time=p["times"][k], zero_point=p["zero_points"][k],
                               bias=p["biases"][k]) for k in range(n)]
    psfs = [load_psf_model(path, oversampling=p["oversampling"][k])
            for k, path in enumerate(args.psf)]
    have_segmentation = all(e.segmentation is not None for e in exposures)
    if args.catalog:
        catalogue = args.catalog
        if not have_segmentation and not args.no_segmentation:
            found = sep_detect(exposures, detection)
            exposures = with_segmentation(exposures, found.segmentation)
    else:
        if have_segmentation:
            # The user's segmentation maps are kept; SEP only finds the objects.
            catalogue = sep_detect(exposures, detection).catalogue
        else:
            catalogue, exposures = detect_and_segment(exposures, detection)
        print(f"lensmc measure: detected {len(catalogue)} objects", file=sys.stderr)
        _write_detections(args, catalogue)
    return _measure_and_write(args, format, exposures, psfs, catalogue, measure_config,
                              config, client, start)


def _measure_detectors(args, format, measure_config, config, detection, client, p, start):
    """The run on inputs read by windows: every detector (image HDU) of every image is an
    input, its maps and PSFs in the image's layout (a single image is one detector).
    Without a catalogue, the objects are detected detector by detector."""
    from .pipeline.detectors import detector_psfs, open_exposure_file

    exposures, psfs = [], []
    # --psf: one file for all images, one per image, or one per detector of every image.
    per_detector = len(args.psf) not in (1, len(args.image))
    first = 0
    for k, path in enumerate(args.image):
        detectors = open_exposure_file(
            path, weight=p["weights"][k], rms=p["rms"][k], mask=p["masks"][k],
            good_mask=p["good"][k], segmentation=p["segmentations"][k], gain=p["gains"][k],
            exposure_time=p["times"][k], zero_point=p["zero_points"][k], bias=p["biases"][k])
        if per_detector:
            chosen = list(range(first, first + len(detectors)))
            first += len(detectors)
        else:
            chosen = [k if len(args.psf) == len(args.image) else 0]
        psfs += detector_psfs([args.psf[j] for j in chosen], path,
                              [p["oversampling"][j] for j in chosen])
        exposures += detectors
    catalogue = args.catalog
    if not catalogue:
        from .pipeline.detector_detection import detect_detectors

        catalogue = detect_detectors(exposures, detection)
        print(f"lensmc measure: detected {len(catalogue)} objects on {len(exposures)} "
              f"detector(s)", file=sys.stderr)
        _write_detections(args, catalogue)
    return _measure_and_write(args, format, exposures, psfs, catalogue, measure_config,
                              config, client, start)


def _write_detections(args, catalogue):
    """Keep the detection catalogue in --detections, if given (written atomically)."""
    if args.detections:
        from .output_files import atomic_output

        with atomic_output(args.detections) as temporary:
            catalogue.write(temporary, format="fits", overwrite=True)


def _measure_and_write(args, format, exposures, psfs, catalogue, measure_config, config,
                       client, start):
    from .pipeline import measure_catalogue, write_catalogue
    from .rendering import TemplateBank

    n = len(args.image)
    result = measure_catalogue(exposures, psfs, catalogue, measure_config=measure_config,
                               config=config, bank=TemplateBank.preset(args.model_preset),
                               workers=args.workers,
                               run_dir=args.run_dir, progress=not args.no_progress,
                               return_chains=args.chains, client=client,
                               threads=args.threads)
    table, chains = result if args.chains else (result, None)
    try:
        write_catalogue(table, args.output, chains=chains, format=format)
    except OutputWriteError as error:
        kept = (f"the measured rows are kept in {args.run_dir}: rerun the same command "
                f"once the fault is fixed" if args.run_dir else
                "no --run-dir was given, so the rows are lost")
        raise OutputWriteError(error.errno, f"{error.strerror}; {kept}") from None
    flagged = int((table["FIT_FLAGS"] != 0).sum()) if len(table) else 0
    print(f"lensmc measure: {len(table)} objects ({flagged} flagged) on {n} exposure(s) in "
          f"{time.perf_counter() - start:.1f} s", file=sys.stderr)
    print(args.output)
    return 0
