"""Measuring one object group from explicit inputs: stamps, local WCS, the engine, rows.

:func:`measure_group_task` is a pure function of a :class:`WorkerContext` (everything a
worker holds for a run: exposures, PSFs, catalogue, settings, the template bank and the
caches built from them) and a :class:`~.tasks.GroupTask`. It never raises: a group that
fails comes back as flagged rows. Its random stream is seeded from (seed, the group's
first object id), so its rows do not depend on where, when or next to what it runs.

Per group and exposure (paper Sect. 2.4): the stamp side follows the object's size
(:mod:`.stamp_sizing`); the mask combines the user's mask and the segments of other
groups, dilated by one pixel, the local median background is subtracted and the noise
estimated after masking (:mod:`.stamps`), and the fitted model's own light on the
background pixels is added back before a second fit (:mod:`.background_refit`,
``PipelineConfig.background_refit``); the local WCS Jacobian comes from 9 points on a
0.3" grid by least squares, in the tangent plane at the group centre; the PSF is the
exposure's PSF model at the group centre (:mod:`.psf_cache`; where the model is not valid
that exposure is left out and the rows are flagged PSF_INVALID); each exposure's own
WCS places the objects in its pixels, which carries the astrometric offsets between
dithered exposures; pixels are normalised to e-/s at the mean zero point.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Dict, List, Mapping, Sequence

import numpy as np

from ..config import map_only_config
from ..measure import MEASUREMENT_FLAGS, Exposure, MeasureConfig, measure_group
from ..metacal.pipeline import StampSource, fill_metacal_rows
from ..rendering import PSFConvolver, TemplateBank
from ..self_calibration import SelfcalStamp
from .catalogue import PIPELINE_FLAGS, empty_row
from .inputs import ExposureInput, PSFInput
from .local_wcs import local_jacobian
from .psf_cache import ConvolverCache
from .psf_models import PSFInvalidError
from .rows import flag_rows, measured_row
from .selfcal_rows import fill_selfcal_rows
from .background_refit import model_background, restore_background
from .stamp_sizing import choose_stamp, psf_radii
from .stamps import cut_stamp, footprint_mask
from .tasks import GroupTask

if TYPE_CHECKING:  # run.py imports this module
    from .run import PipelineConfig

__all__ = ["WorkerContext", "GroupResult", "measure_group_task", "failed_result", "engine_id"]

log = logging.getLogger(__name__)


@dataclass
class WorkerContext:
    """What a worker holds for one run; built once per worker, shared by its tasks.

    Attributes
    ----------
    exposures : list of ExposureInput
    psfs : list of PSFInput or PSFModel
        One per exposure.
    catalogue : dict of numpy.ndarray
        ``id``, ``ra``, ``dec``, ``size`` (:func:`~lensmc.pipeline.inputs.read_catalogue`).
    config : PipelineConfig
    measure_config : MeasureConfig
    bank : TemplateBank
    zero_point : float
        The common zero point of the output fluxes (the exposures' mean).
    factors : list of float
        Per exposure, ADU → e-/s at `zero_point`.

    Notes
    -----
    The PSF convolvers (one per exposure and stamp size for image PSFs, and per position
    quantum for PSF models that vary, :mod:`.psf_cache`) and the PSFs' light radii are
    cached here as tasks need them. The caches are guarded by a lock, so
    threads of one process may share a context; a cached value is the same whichever
    task built it, so caching never changes a result.
    """

    exposures: List[ExposureInput]
    psfs: List[PSFInput]
    catalogue: Mapping[str, np.ndarray]
    config: "PipelineConfig"
    measure_config: MeasureConfig
    bank: TemplateBank
    zero_point: float
    factors: List[float]
    _convolvers: ConvolverCache = field(default_factory=ConvolverCache, repr=False)
    _psf_radii: Dict[int, np.ndarray] = field(default_factory=dict, repr=False)
    _footprint_tree: Any = field(default=None, repr=False)
    _lock: Any = field(default_factory=threading.Lock, repr=False)
    _map_config: Any = field(default=None, repr=False)

    def map_config(self) -> MeasureConfig:
        """`measure_config` stopping at the MAP (the background correction's first pass)."""
        with self._lock:
            if self._map_config is None:
                self._map_config = map_only_config(self.measure_config)
            return self._map_config

    def footprints_near(self, ra: float, dec: float, radius: float) -> np.ndarray:
        """Catalogue rows with a light footprint (``catalogue["footprint"]``, arcsec) that
        reaches within `radius` arcsec of (ra, dec), degrees."""
        footprint = self.catalogue.get("footprint")
        if footprint is None:
            return np.zeros(0, dtype=np.int64)
        with self._lock:
            tree = self._footprint_tree
            if tree is None:
                tree = self._footprint_tree = _sky_tree(self.catalogue)
        reach = radius + float(np.max(footprint, initial=0.0))
        rows = np.asarray(tree.query_ball_point(_unit_vector(ra, dec), _chord(reach)),
                          dtype=np.int64)
        rows = rows[footprint[rows] > 0]
        if not len(rows):
            return rows
        a, d = self.catalogue["ra"][rows], self.catalogue["dec"][rows]
        distance = np.linalg.norm(_unit_vector(a, d) - _unit_vector(ra, dec), axis=-1)
        return np.sort(rows[distance <= _chord(radius + footprint[rows])])

    def convolver(self, e: int, n: int, x: float, y: float) -> PSFConvolver:
        """The PSF convolver of exposure `e` for stamps of side `n` at pixel (x, y); raises
        PSFInvalidError where the PSF model is not usable."""
        return self._convolvers.get(e, self.psfs[e], n, x, y)

    def psf_radii(self, e: int) -> np.ndarray:
        """The 50% and 90% light radii of exposure `e`'s PSF, native pixels."""
        with self._lock:
            cached = self._psf_radii.get(e)
        if cached is None:
            cached = psf_radii(self.psfs[e])
            with self._lock:
                cached = self._psf_radii.setdefault(e, cached)
        return cached


@dataclass
class GroupResult:
    """The rows (one per member, in task order) and chains (by object id) of one task."""

    task_id: int
    rows: List[Dict[str, Any]]
    chains: Dict[int, np.ndarray]


def engine_id(object_id: int) -> int:
    """The engine seeds from unsigned ids: negative catalogue ids (Euclid's) wrap modulo 2^64."""
    return int(object_id) % (1 << 64)


def _unit_vector(ra, dec):
    a, d = np.radians(ra), np.radians(dec)
    return np.stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)], axis=-1)


def _chord(arcsec):
    return 2.0 * np.sin(0.5 * np.radians(arcsec / 3600.0))


def _sky_tree(catalogue):
    """A k-d tree of the catalogue's unit vectors (objects without a position far away)."""
    from scipy.spatial import cKDTree

    xyz = _unit_vector(catalogue["ra"], catalogue["dec"])
    return cKDTree(np.where(np.isfinite(xyz), xyz, 10.0))


def _neighbour_mask(context: WorkerContext, exposure, members: Sequence[int], ra0, dec0,
                    n: int):
    """``extra_mask`` for :func:`~.stamps.cut_stamp`: the footprints of the objects outside
    the group that reach its stamp (PipelineConfig.mask_footprints), or None."""
    if not context.config.mask_footprints:
        return None
    scale = context.config.pixel_scale or exposure.pixel_scale
    rows = context.footprints_near(ra0, dec0, n * scale / np.sqrt(2.0))
    rows = rows[~np.isin(rows, list(members))]
    if not len(rows):
        return None
    cat = context.catalogue
    xs, ys = (np.atleast_1d(np.asarray(v, dtype=np.float64))
              for v in exposure.wcs.world_to_pixel_values(cat["ra"][rows], cat["dec"][rows]))
    radii = cat["footprint"][rows] / scale
    return lambda side, origin: footprint_mask(side, origin, xs, ys, radii)


def _group_centre(ra, dec):
    """Mean position of the members (the RA mean on the circle, so groups across 0 work)."""
    ra0 = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(ra))))) % 360.0)
    return ra0, float(np.mean(dec))


def _on_image(context: WorkerContext, ra, dec) -> np.ndarray:
    """Per member: is its own position finite and inside some exposure? A member off every
    exposure is flagged OFF_IMAGE on its own; the others are measured without it."""
    on = np.zeros(len(ra), dtype=bool)
    finite = np.isfinite(ra) & np.isfinite(dec)
    if not np.any(finite):
        return on
    for exposure in context.exposures:
        xs, ys = (np.atleast_1d(np.asarray(v, dtype=np.float64))
                  for v in exposure.wcs.world_to_pixel_values(ra[finite], dec[finite]))
        ny, nx = exposure.image.shape
        with np.errstate(invalid="ignore"):
            inside = ((-0.5 <= xs) & (xs < nx - 0.5) & (-0.5 <= ys) & (ys < ny - 0.5))
        on[np.flatnonzero(finite)[inside]] = True
    return on


def _group_segments(exposure, xs, ys):
    """The segment ids under the members' positions (the group's own, never masked)."""
    segments = set()
    if exposure.segmentation is not None:
        ny, nx = exposure.image.shape
        for x, y in zip(xs, ys):
            ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
            if 0 <= ix < nx and 0 <= iy < ny and exposure.segmentation[iy, ix] != 0:
                segments.add(int(exposure.segmentation[iy, ix]))
    return segments


def _stamps(context: WorkerContext, members: Sequence[int], ra, dec):
    """Every exposure's stamp of the group: (engine exposures, unmasked fractions,
    exposures covering the centre, stamp side or None, PSF_INVALID or 0, and per engine
    exposure its (StampData, convolver, jacobian, positions), and the metacal StampSources)."""
    cat, config = context.catalogue, context.config
    ra0, dec0 = _group_centre(ra, dec)
    stamps, unmasked, covered, n, psf_flag, parts = [], [], 0, None, 0, []
    sources = []  # what each stamp was made of, for metacal
    for e, exposure in enumerate(context.exposures):
        xs, ys = (np.atleast_1d(np.asarray(v, dtype=np.float64))
                  for v in exposure.wcs.world_to_pixel_values(ra, dec))
        xc, yc = (float(v) for v in exposure.wcs.world_to_pixel_values(ra0, dec0))
        ny, nx = exposure.image.shape
        if not (np.isfinite(xc) and np.isfinite(yc)
                and -0.5 <= xc < nx - 0.5 and -0.5 <= yc < ny - 0.5):
            continue
        covered += 1
        segments = _group_segments(exposure, xs, ys)
        if n is None:
            extent = float(np.max(np.hypot(xs - xc, ys - yc)))
            n = choose_stamp(exposure, context.psfs[e], xc, yc, extent, segments,
                             cat["size"][list(members)], config.min_stamp,
                             config.size_factor, radii=context.psf_radii(e))
        stamp = cut_stamp(exposure, xc, yc, n, segments, context.factors[e], config.noise,
                          _neighbour_mask(context, exposure, members, ra0, dec0, n))
        if stamp is None:
            continue
        scale = config.pixel_scale or exposure.pixel_scale
        jacobian, _ = local_jacobian(exposure.wcs, xc, yc, ra0, dec0,
                                     grid=config.jacobian_grid, pixel_scale=scale)
        # Member positions in the stamp from this exposure's own WCS: they carry the
        # astrometric offsets between (dithered) exposures.
        positions = np.column_stack([xs - stamp.origin[0], ys - stamp.origin[1]])
        try:  # the PSF at the group's own position on this exposure
            convolver = context.convolver(e, n, xc, yc)
        except PSFInvalidError as error:  # this exposure is not used; the rows say so
            log.info("%s", error)
            psf_flag = PIPELINE_FLAGS["PSF_INVALID"]
            continue
        stamps.append(Exposure(stamp.data, stamp.weight, convolver, jacobian, positions))
        parts.append((stamp, convolver, jacobian, positions))
        sources.append(StampSource(stamp.data, stamp.weight, context.psfs[e], xc, yc,
                                   jacobian, positions))
        unmasked.append(stamp.unmasked_fraction)
    return stamps, unmasked, covered, n, psf_flag, parts, sources


def _fit_with_background_refit(context: WorkerContext, stamps: List[Exposure],
                               parts: List[Any], ids: List[int]) -> List[Any]:
    """Fit with the fitted model's light on the background pixels added back
    (:mod:`.background_refit`).

    The correction needs only the MAP, so the first pass stops there (the MCMC runs once,
    on the corrected data): about 1.3x the cost of one fit with the default chain, 2x with
    ``map_only``. A group with nothing to correct is fitted on its stamps as they are.
    """
    config = context.measure_config
    first = measure_group(stamps, ids, context.bank, context.map_config())
    offsets = model_background(stamps, [p[0].background_pixels for p in parts],
                               [p[0].noise for p in parts],
                               first, context.bank, config.prior)
    if offsets is None or not any(offsets):
        return first if config.map_only else measure_group(stamps, ids, context.bank, config)
    restored = []
    for (stamp, convolver, jacobian, positions), level in zip(parts, offsets):
        restored.append(Exposure(restore_background(stamp.data, stamp.weight, level),
                                 stamp.weight, convolver, jacobian, positions))
    return measure_group(restored, ids, context.bank, config)


def _frames(context: WorkerContext) -> int:
    """Exposures of the run: the detectors of one exposure (one ``frame``) count once."""
    return len({e.frame if e.frame is not None else k
                for k, e in enumerate(context.exposures)})


def failed_result(catalogue: Mapping[str, np.ndarray], task: GroupTask) -> GroupResult:
    """The result of a task whose worker failed: its rows, flagged MEASUREMENT_ERROR."""
    rows = [empty_row(int(catalogue["id"][i]), task.group_id, task.group_size)
            for i in task.members]
    flag_rows(rows, PIPELINE_FLAGS["MEASUREMENT_ERROR"] | task.flags)
    return GroupResult(task.task_id, rows, {})


def measure_group_task(context: WorkerContext, task: GroupTask) -> GroupResult:
    """Measure one group; never raises (a failure flags the group's rows).

    Parameters
    ----------
    context : WorkerContext
    task : GroupTask

    Returns
    -------
    GroupResult
        One row per member in task order, and the kept chains when
        ``measure_config.keep_chain`` is set.
    """
    cat, members = context.catalogue, list(task.members)
    ids = [int(cat["id"][i]) for i in members]
    rows = [empty_row(i, task.group_id, task.group_size) for i in ids]
    chains: Dict[int, np.ndarray] = {}
    try:
        ra, dec = cat["ra"][members], cat["dec"][members]
        on = _on_image(context, ra, dec)
        off_image = PIPELINE_FLAGS["OFF_IMAGE"] | task.flags
        if not np.any(on):
            flag_rows(rows, off_image)
            return GroupResult(task.task_id, rows, chains)
        # Members off every exposure are flagged alone; the rest are measured together.
        flag_rows([rows[k] for k in np.flatnonzero(~on)], off_image)
        kept = [int(k) for k in np.flatnonzero(on)]
        measured = [members[k] for k in kept]
        stamps, unmasked, covered, n, psf_flag, parts, sources = _stamps(
            context, measured, ra[on], dec[on])
        if covered == 0 or not stamps:
            flag = PIPELINE_FLAGS["OFF_IMAGE"] if covered == 0 else \
                psf_flag or MEASUREMENT_FLAGS["NO_DATA"]
            flag_rows([rows[k] for k in kept], flag | task.flags, n or 0)
            return GroupResult(task.task_id, rows, chains)
        engine_ids = [engine_id(ids[k]) for k in kept]
        if context.config.background_refit:
            results = _fit_with_background_refit(context, stamps, parts, engine_ids)
        else:
            results = measure_group(stamps, engine_ids, context.bank, context.measure_config)
        for k, m, i in zip(kept, results, measured):
            r = rows[k] = measured_row(m, cat, i, task.group_id, task.group_size,
                                       context.zero_point, task.flags | psf_flag, len(stamps),
                                       _frames(context), n, float(np.mean(unmasked)))
            if context.measure_config.keep_chain:
                chain = np.asarray(m["chain"], dtype=np.float64)
                if chain.size:
                    chains[r["OBJECT_ID"]] = chain
        if context.config.calibrate == "metacal":
            fill_metacal_rows(sources, [engine_id(ids[k]) for k in kept],
                              [rows[k] for k in kept], context.bank, context.measure_config)
        elif context.config.calibrate == "self":
            fill_selfcal_rows([SelfcalStamp(p[0].weight, p[1], p[2], p[3]) for p in parts],
                              engine_ids, results, [rows[k] for k in kept], context.bank,
                              context.measure_config, context.config.selfcal_realisations)
    except Exception as error:  # one bad group must not stop the catalogue
        log.warning("group %d (objects %s) failed: %s", task.group_id, ids, error)
        flag_rows(rows, PIPELINE_FLAGS["MEASUREMENT_ERROR"] | task.flags)
        chains = {}
    return GroupResult(task.task_id, rows, chains)
