"""Measuring a catalogue on survey exposures: group, measure, collect.

The work is split by friend-of-friend group (:mod:`.tasks`). Each group is measured by the
pure function :func:`~.group_measurement.measure_group_task`, wherever it runs
(:mod:`.executor`: in this process, a local pool of processes, or a Dask cluster), and its
random stream is seeded from (seed, the group's first object id), so the catalogue is the
same for any executor and number of workers. With a run directory (:mod:`.checkpoint`),
each sky tile is written to a file of its own once all its groups are measured, and
skipped when the run is started again, so an interrupted run resumes without losing or
duplicating rows; the directory's manifest records a fingerprint of the inputs, settings
and versions, and the tile grid, and a different run is refused.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import uuid
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Tuple, Union

import numpy as np
from astropy.table import Table

from ..config import config_from_dict, config_to_dict
from ..errors import InvalidArgumentError
from ..measure import MeasureConfig
from ..rendering import TemplateBank
from ..self_calibration import DEFAULT_REALISATIONS
from .catalogue import build_chain_table, build_table
from .checkpoint import RunDirectory, fingerprint
from .executor import (InProcessExecutor, LocalPoolExecutor, RunInputs, ThreadExecutor,
                       bank_parameters)
from .fits_windows import fingerprint_view
from .footprints import catalogue_footprints
from .inputs import ExposureInput, PSFInput, read_catalogue
from .psf_models import PSFModel
from .progress import Progress, summarise
from .stamp_sizing import STAMP_SIZES
from .tasks import build_tasks
from .tiles import build_tiles

__all__ = ["PipelineConfig", "measure_catalogue", "measure_config_to_dict",
           "measure_config_from_dict"]

log = logging.getLogger(__name__)


@dataclass
class PipelineConfig:
    """Settings of a catalogue run (the engine's are in MeasureConfig).

    Attributes
    ----------
    r_friend : float
        Friend-of-friend linking length, arcsec; 0 measures every object alone.
    max_group_size : int
        Larger groups are not sampled jointly: each member is measured alone, its
        neighbours masked by the segmentation, and flagged GROUP_TOO_LARGE.
    noise : {"background", "weight"}
        Pixel weights from the local background noise or from the weight/rms maps.
    min_stamp : int
        Smallest stamp side, pixels.
    size_factor : float
        The stamp spans at least this many disc scale lengths (paper App. A: 18).
    jacobian_grid : float
        Side of the 3x3 grid of the local WCS fit, arcsec (paper: 0.3").
    pixel_scale : float or None
        Pixel scale (arcsec) to size the Jacobian grid; None: each exposure's, from its WCS.
    tile_size : float or None
        Side of the sky tiles sent to the workers, arcsec (:mod:`.tiles`); None: the whole
        field is one tile. Decides only how the work is cut, never the rows, so it is
        left out of the run's fingerprint (a run directory records it apart, and is
        resumed only with the same tile size).
    background_refit : bool
        Fit each group a second time with its fitted model's light on the background
        pixels added back to the data (:mod:`.background_refit`): removes a bias of the
        local background estimate (m ~ +1.5e-3 at nominal noise); the first fit stops at
        the MAP, so this costs one extra MAP fit per group.
    calibrate : {None, "metacal"}
        "metacal": also measure each object's metacalibration response (the METACAL_*
        columns, :mod:`lensmc.metacal`), at about five times the cost of the fit.
        "self": also self-calibrate each object's MAP ellipticity for noise bias from noise
        realisations of its own fitted model (the SELFCAL_* columns,
        :mod:`lensmc.self_calibration`), at `selfcal_realisations` extra MAP fits per group.
    selfcal_realisations : int
        Noise realisations per group for ``calibrate="self"`` (at least 2).
    grouping : {"fof", "footprint"}
        "fof": friend-of-friend groups at `r_friend`; "footprint": those groups merged
        further where the objects' light footprints overlap, never beyond
        `max_group_size` (:mod:`.footprints`; needs the catalogue's FLUX and FLUX_RADIUS).
    footprint_threshold : float
        A footprint's edge, in units of the pixel noise of all exposures together.
    mask_footprints : bool
        Mask the footprints of objects outside the group as well as their segments
        (never the group's own segments).
    """

    r_friend: float = 1.0
    max_group_size: int = 5
    noise: str = "background"
    min_stamp: int = 64
    size_factor: float = 18.0
    jacobian_grid: float = 0.3
    pixel_scale: Optional[float] = None
    tile_size: Optional[float] = 60.0
    background_refit: bool = True
    calibrate: Optional[str] = None
    selfcal_realisations: int = DEFAULT_REALISATIONS
    grouping: str = "fof"
    footprint_threshold: float = 1.0
    mask_footprints: bool = False

    def validate(self) -> None:
        """Raise InvalidArgumentError naming the first unusable setting."""
        if self.calibrate not in (None, "metacal", "self"):
            raise InvalidArgumentError("calibrate: must be None, 'metacal' or 'self'")
        if not (isinstance(self.selfcal_realisations, (int, np.integer))
                and not isinstance(self.selfcal_realisations, bool)
                and self.selfcal_realisations >= 2):
            raise InvalidArgumentError("selfcal_realisations: must be an integer >= 2")
        if self.noise not in ("background", "weight"):
            raise InvalidArgumentError("noise: must be 'background' or 'weight'")
        if not (int(self.max_group_size) == self.max_group_size and self.max_group_size >= 1):
            raise InvalidArgumentError("max_group_size: must be an integer >= 1")
        if not (np.isfinite(self.r_friend) and self.r_friend >= 0):
            raise InvalidArgumentError("r_friend: must be >= 0")
        if not STAMP_SIZES[0] <= self.min_stamp <= STAMP_SIZES[-1]:
            raise InvalidArgumentError(f"min_stamp: must be in [{STAMP_SIZES[0]}, "
                                       f"{STAMP_SIZES[-1]}] pixels")
        if not (np.isfinite(self.size_factor) and self.size_factor > 0):
            raise InvalidArgumentError("size_factor: must be positive")
        if not (np.isfinite(self.jacobian_grid) and self.jacobian_grid > 0):
            raise InvalidArgumentError("jacobian_grid: must be positive")
        if self.pixel_scale is not None and not (np.isfinite(self.pixel_scale)
                                                 and self.pixel_scale > 0):
            raise InvalidArgumentError("pixel_scale: must be positive (or None)")
        if self.grouping not in ("fof", "footprint"):
            raise InvalidArgumentError("grouping: must be 'fof' or 'footprint'")
        if not (np.isfinite(self.footprint_threshold) and self.footprint_threshold > 0):
            raise InvalidArgumentError("footprint_threshold: must be positive")
        if self.tile_size is not None and not (np.isfinite(self.tile_size)
                                               and self.tile_size > 0):
            raise InvalidArgumentError("tile_size: must be positive (or None)")


# The schema-driven serialisation, under the names this module has always exported.
measure_config_to_dict = config_to_dict
measure_config_from_dict = config_from_dict


def _positive_integer(value, name):
    if isinstance(value, bool) or not (int(value) == value and value >= 1):
        raise InvalidArgumentError(f"{name}: must be a positive integer, got {value!r}")
    return int(value)


def _check_inputs(exposures, psfs, workers, threads, client):
    exposures, psfs = list(exposures), list(psfs)
    if not exposures:
        raise InvalidArgumentError("exposures: need at least one exposure")
    for k, e in enumerate(exposures):
        if not isinstance(e, ExposureInput):
            raise InvalidArgumentError(f"exposures[{k}]: expected an ExposureInput")
    if len(psfs) == 1 and len(exposures) > 1:
        psfs = psfs * len(exposures)
    if len(psfs) != len(exposures):
        raise InvalidArgumentError(f"psfs: need one PSF per exposure ({len(exposures)}), "
                                   f"got {len(psfs)}")
    for k, p in enumerate(psfs):
        if not isinstance(p, PSFModel):
            raise InvalidArgumentError(f"psfs[{k}]: expected a PSFInput or a PSFModel")
    workers = _positive_integer(workers, "workers")
    threads = _positive_integer(threads, "threads")
    if client is not None and workers != 1:
        raise InvalidArgumentError("workers: the cluster of `client` decides the workers; "
                                   "give one or the other")
    if threads != 1 and (workers != 1 or client is not None):
        raise InvalidArgumentError("threads: measure on threads of this process, or on "
                                   "worker processes (workers, client), not both")
    return exposures, psfs, workers, threads


def _executor(inputs, bank, todo, workers, threads, client):
    """The executor of a run and its name (one tile needs no pool)."""
    if client is not None:
        from .dask_executor import DaskExecutor  # Dask is imported only when used

        return DaskExecutor(inputs, client), "dask"
    if workers > 1 and len(todo) > 1:
        return LocalPoolExecutor(inputs, workers), "processes"
    if threads > 1 and len(todo) > 1:
        return ThreadExecutor(inputs.build_context(bank), threads), "threads"
    return InProcessExecutor(inputs.build_context(bank)), "in-process"


#: The logger of the per-tile records: one JSON object per finished tile, as the message
#: (``lensmc measure --log-file`` writes them one per line).
tile_log = logging.getLogger("lensmc.tiles")


class _TileLog:
    """Counts a run's results by tile and worker; logs each tile as it completes, and hands
    its results to `store` (the run directory, if any) to be written.

    Parameters
    ----------
    tiles : list of (tile number, tasks)
        The tiles being run, each with its number in the run's whole list of tiles.
    store : RunDirectory or None
    """

    def __init__(self, tiles, store=None):
        self.tile_of = {t.task_id: k for k, tile in tiles for t in tile}
        self.left = {k: len(tile) for k, tile in tiles}
        self.results = {k: [] for k, _ in tiles}
        self.stats = {k: {"objects": 0, "flagged": 0, "seconds": 0.0, "workers": set()}
                      for k, _ in tiles}
        self.first = {k: tile[0].task_id if tile else -1 for k, tile in tiles}
        self.store = store
        self.per_worker = {}
        self.start = time.perf_counter()

    def add(self, result):
        worker = getattr(result, "worker", "") or "unknown"
        seconds = float(getattr(result, "seconds", 0.0))
        n, t = self.per_worker.get(worker, (0, 0.0))
        self.per_worker[worker] = (n + len(result.rows), t + seconds)
        k = self.tile_of.get(result.task_id)
        if k is None:
            return
        stats = self.stats[k]
        stats["objects"] += len(result.rows)
        stats["flagged"] += sum(1 for r in result.rows if int(r["FIT_FLAGS"]) != 0)
        stats["seconds"] += seconds
        stats["workers"].add(worker)
        self.results[k].append(result)
        self.left[k] -= 1
        if self.left[k]:
            return
        results = self.results.pop(k)
        # A tile whose worker failed (rows flagged by the executor, not measured) is not
        # written: a rerun of the run directory measures it again.
        failed = any(getattr(r, "executor_failed", False) for r in results)
        if self.store is not None:
            if failed:
                log.warning("tile %d is not written to the run directory: its worker "
                            "failed; rerun to measure it again", k)
            else:
                self.store.write_tile(k, results)
        if tile_log.isEnabledFor(logging.INFO):
            tile_log.info("%s", json.dumps({
                "event": "tile", "tile": k, "first_task": self.first[k],
                "objects": stats["objects"], "flagged": stats["flagged"],
                "measure_seconds": round(stats["seconds"], 4),
                "elapsed_seconds": round(time.perf_counter() - self.start, 3),
                "workers": sorted(stats["workers"]), "failed": failed,
                "written": self.store is not None and not failed}))


def _execute(executor, todo, done, bar, tiles):
    """Run the tiles `todo`, recording each result in `done` once, as it comes back, and in
    `tiles` (a :class:`_TileLog`, which writes finished tiles to the run directory);
    returns the number of objects measured."""
    measured = 0
    try:
        for result in executor.run(todo):
            if result.task_id in done:  # a tile rerun after a lost worker: recorded once
                continue
            done[result.task_id] = (result.rows, result.chains)
            measured += len(result.rows)
            tiles.add(result)
            bar.update(result)
    finally:
        bar.close()
    return measured


def measure_catalogue(exposures: Sequence[ExposureInput], psfs: Sequence[PSFInput],
                      catalogue: Any, measure_config: Optional[MeasureConfig] = None,
                      config: Optional[PipelineConfig] = None, workers: int = 1,
                      bank: Optional[TemplateBank] = None,
                      run_dir: Optional[Union[str, os.PathLike]] = None,
                      progress: bool = True, return_chains: bool = False,
                      client: Any = None,
                      threads: int = 1) -> Union[Table, Tuple[Table, Table]]:
    """Measure every object of `catalogue` on `exposures`.

    Parameters
    ----------
    exposures : list of ExposureInput
    psfs : list of PSFInput
        One per exposure (or one for all).
    catalogue : astropy.table.Table or path of a FITS table
        OBJECT_ID and RA/DEC (degrees) or X/Y pixel positions in the first exposure (see
        :func:`~lensmc.pipeline.inputs.read_catalogue`).
    measure_config : MeasureConfig, optional
    config : PipelineConfig, optional
    workers : int
        Local processes (started from a clean interpreter, never forked from this one:
        see :data:`~.executor.START_METHOD`); results do not depend on it.
    bank : TemplateBank, optional
        Used as is in this process; other processes rebuild it from its configuration.
    run_dir : path, optional
        Run directory (:mod:`.checkpoint`): each finished sky tile is written there as a
        file of its own, and a run started again on it skips the tiles it holds. A
        directory of another run (inputs, settings, versions or tile size) is refused.
    progress : bool
        Show a progress bar over objects, and the run's summary at the end.
    return_chains : bool
        Keep the MCMC chains and return them as a second table.
    client : distributed.Client, optional
        Run the groups on this Dask cluster instead (then `workers` must stay 1). The
        inputs are sent once per worker; PSF callables must be picklable.
    threads : int
        Threads of this process, sharing the bank, convolvers and inputs (with
        ``workers=1`` and no `client`); results do not depend on it.

    Returns
    -------
    astropy.table.Table, or (Table, Table) with `return_chains`
        One row per input object, in input order (and the chains, one row per sample).
    """
    config = config or PipelineConfig()
    config.validate()
    measure_config = measure_config or MeasureConfig()
    measure_config.validate()
    # A private copy: keep_chain may change, and the caller's object stays as it was.
    measure_config = measure_config_from_dict(measure_config_to_dict(measure_config))
    if return_chains:
        measure_config.keep_chain = True
    exposures, psfs, workers, threads = _check_inputs(exposures, psfs, workers, threads,
                                                      client)
    cat = read_catalogue(catalogue, wcs=exposures[0].wcs)
    zero_point = float(np.mean([e.zero_point for e in exposures]))
    footprints = None
    if config.grouping == "footprint" or config.mask_footprints:
        cat["footprint"] = footprints = catalogue_footprints(cat, exposures, zero_point,
                                                             config.footprint_threshold)
    tasks = build_tasks(cat, config.r_friend, config.max_group_size,
                        footprints if config.grouping == "footprint" else None)
    # Every setting that can change a row (the tiling cannot: it is left out).
    settings = {"pipeline": {k: v for k, v in config.__dict__.items() if k != "tile_size"},
                "measure": measure_config_to_dict(measure_config)}
    bank = bank or TemplateBank()

    tiles = build_tiles(tasks, cat, config.tile_size)
    done, store, key = {}, None, None
    if run_dir is not None:
        key = fingerprint([fingerprint_view(e) for e in exposures], psfs, cat, settings)
        store = RunDirectory(run_dir, key, config.tile_size)
        done = store.open(tiles, cat["id"])
    # A tile file holds all of its tile's tasks or none: a tile is done or to measure whole.
    numbered = [(k, tile) for k, tile in enumerate(tiles)
                if any(t.task_id not in done for t in tile)]
    todo = [tile for _, tile in numbered]
    # The workers' key: the fingerprint when there is one, else any name unique to the run.
    inputs = RunInputs(key=key or uuid.uuid4().hex, exposures=exposures, psfs=psfs,
                       catalogue=cat, config=config, measure_config=settings["measure"],
                       bank=bank_parameters(bank), zero_point=zero_point)
    try:
        executor, name = _executor(inputs, bank, todo, workers, threads, client)
        start = time.perf_counter()
        bar = Progress(len(cat["id"]), sum(len(rows) for rows, _ in done.values()), progress,
                       name)
        tile_stats = _TileLog(numbered, store)
        measured = _execute(executor, todo, done, bar, tile_stats)
    finally:
        if store is not None:
            store.close()

    by_id, chains = {}, {}
    for rows, task_chains in done.values():
        for row in rows:
            by_id[row["OBJECT_ID"]] = row
        chains.update(task_chains)
    rows = [by_id[int(i)] for i in cat["id"]]
    summary = summarise(rows, measured, time.perf_counter() - start, name, executor.workers,
                        tile_stats.per_worker)
    log.info("%s", summary)
    if progress:
        print(f"lensmc: {summary}", file=sys.stderr)
    header = {"pipeline": config.__dict__, "measure": settings["measure"],
              "zero_point": zero_point, "exposures": [e.name for e in exposures]}
    table = build_table(rows, header)
    table.meta["ZP"] = zero_point
    if return_chains:
        return table, build_chain_table(chains, cat["id"])
    return table
