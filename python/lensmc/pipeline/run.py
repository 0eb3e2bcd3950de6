"""Measuring a catalogue on survey exposures: group, cut stamps, measure, collect.

The work is split by friend-of-friend group. Each group's random stream is seeded from
(seed, the group's first object id), so the catalogue is the same for any number of
workers and in any process. With a checkpoint file, finished groups are appended as they
complete and skipped when the run is started again, so an interrupted run resumes without
losing or duplicating rows.
"""

import json
import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
import sep
from tqdm import tqdm

from ..errors import InvalidArgumentError
from ..measure import Exposure, MeasureConfig, measure_group
from ..rendering import PSFConvolver, TemplateBank
from .catalogue import PIPELINE_FLAGS, build_table, empty_row
from .grouping import friends_of_friends
from .local_wcs import local_jacobian
from .stamps import cut_stamp

__all__ = ["PipelineConfig", "measure_catalogue"]

log = logging.getLogger(__name__)

#: Stamp sides the pipeline chooses from (the paper's model sizes, 3.2" to 38.4" at 0.1").
STAMP_SIZES = (32, 48, 64, 96, 128, 192, 256, 384)


@dataclass
class PipelineConfig:
    """Settings of a catalogue run (the engine's are in MeasureConfig)."""

    r_friend: float = 1.0          # arcsec
    max_group_size: int = 5        # larger groups: members measured alone, flagged
    noise: str = "background"      # or "weight": weights from the weight maps
    min_stamp: int = 64            # pixels; the PSF needs room
    size_factor: float = 18.0      # stamp >= size_factor x r_e estimate (paper App. A)
    pixel_scale: float = 0.1       # arcsec, to size stamps and the Jacobian grid

    def validate(self):
        if self.noise not in ("background", "weight"):
            raise InvalidArgumentError("noise: must be 'background' or 'weight'")
        if self.max_group_size < 1:
            raise InvalidArgumentError("max_group_size: must be >= 1")
        if not self.r_friend >= 0:
            raise InvalidArgumentError("r_friend: must be >= 0")


# Per-process state: set before the workers fork, so they share the inputs copy-on-write.
_STATE = {}


def _choose_stamp(exposure, x, y, extent_pixels, config):
    """Stamp side from a half-light radius estimate (sep) and the group's extent."""
    n = config.min_stamp
    data = exposure.image - exposure.bias
    y0, x0 = int(round(y)), int(round(x))
    half = n
    sub = data[max(y0 - half, 0):y0 + half, max(x0 - half, 0):x0 + half]
    if sub.size and np.isfinite(sub).all():
        sub = np.ascontiguousarray(sub - np.median(sub), dtype=np.float64)
        xs, ys = x - max(x0 - half, 0), y - max(y0 - half, 0)
        try:
            r50, flag = sep.flux_radius(sub, np.array([xs]), np.array([ys]),
                                        np.array([half - 1.0]), 0.5, subpix=5)
            if flag[0] == 0 and np.isfinite(r50[0]):
                # Exponential: r50 = 1.678 r_e; remove the PSF's ~1 px in quadrature.
                re = np.sqrt(max(r50[0] ** 2 - 1.0, 0.0)) / 1.678
                n = max(n, int(np.ceil(config.size_factor * re + 2 * extent_pixels + 8)))
        except Exception:  # a failed size estimate just keeps the minimum stamp
            pass
    n = max(n, int(np.ceil(2 * extent_pixels + config.min_stamp)))
    return next((s for s in STAMP_SIZES if s >= n), STAMP_SIZES[-1])


def _convolver(e, n, psf, x, y):
    if psf.function is None:
        key = (e, n)
        cache = _STATE["convolvers"]
        if key not in cache:
            cache[key] = PSFConvolver(psf.image, stamp_size=n, oversampling=psf.oversampling,
                                      centre=psf.centre)
        return cache[key]
    return PSFConvolver(psf.at(x, y), stamp_size=n, oversampling=psf.oversampling,
                        centre=psf.centre)


def _measure_one_group(task):
    """Measure one group; returns its output rows (never raises)."""
    group_id, members, flags_extra = task
    exposures, psfs, catalogue = _STATE["exposures"], _STATE["psfs"], _STATE["catalogue"]
    config, measure_config = _STATE["config"], _STATE["measure_config"]
    ids = [int(catalogue["id"][i]) for i in members]
    ra = catalogue["ra"][members]
    dec = catalogue["dec"][members]
    rows = [empty_row(i, group_id, len(members)) for i in ids]
    try:
        ra0 = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(ra))))))
        dec0 = float(np.mean(dec))
        stamps, n_used, unmasked = [], 0, []
        n = None
        for e, (exposure, psf) in enumerate(zip(exposures, psfs)):
            xs, ys = exposure.wcs.world_to_pixel_values(ra, dec)
            xc, yc = exposure.wcs.world_to_pixel_values(ra0, dec0)
            xc, yc = float(xc), float(yc)
            ny, nx = exposure.image.shape
            if not (-0.5 <= xc < nx - 0.5 and -0.5 <= yc < ny - 0.5):
                continue
            if n is None:
                extent = float(np.max(np.hypot(xs - xc, ys - yc)))
                n = _choose_stamp(exposure, xc, yc, extent, config)
            segments = set()
            if exposure.segmentation is not None:
                for x, y in zip(xs, ys):
                    ix, iy = int(round(float(x))), int(round(float(y)))
                    if 0 <= ix < nx and 0 <= iy < ny and exposure.segmentation[iy, ix] != 0:
                        segments.add(int(exposure.segmentation[iy, ix]))
            stamp = cut_stamp(exposure, xc, yc, n, segments, _STATE["factors"][e], config.noise)
            if stamp is None:
                continue
            jacobian, offset = local_jacobian(exposure.wcs, xc, yc, ra0, dec0,
                                              pixel_scale=config.pixel_scale)
            # Member positions in the stamp; the tangent-plane offset of the stamp's
            # reference from (ra0, dec0) is already in these pixel positions.
            positions = np.column_stack([np.atleast_1d(xs) - stamp.origin[0],
                                         np.atleast_1d(ys) - stamp.origin[1]])
            stamps.append(Exposure(stamp.data, stamp.weight, _convolver(e, n, psf, xc, yc),
                                   jacobian, positions,
                                   astrometric_offset=(0.0, 0.0)))
            unmasked.append(stamp.unmasked_fraction)
            n_used += 1
        if n_used == 0:
            for r in rows:
                r["FIT_FLAGS"] = PIPELINE_FLAGS["OFF_IMAGE"] | flags_extra
            return group_id, rows
        results = measure_group(stamps, ids, _STATE["bank"], measure_config)
        for r, m, i in zip(rows, results, members):
            _fill_row(r, m, catalogue, i, _STATE["zero_point"])
            r["NEXP"] = n_used
            r["STAMP_SIZE"] = n
            r["UNMASKED_FRACTION"] = float(np.mean(unmasked))
            r["FIT_FLAGS"] = int(m["flags"]) | flags_extra
            if n_used < len(exposures):
                r["FIT_FLAGS"] |= PIPELINE_FLAGS["PARTIAL_COVERAGE"]
    except Exception as error:  # one bad group must not stop the catalogue
        log.warning("group %d (objects %s) failed: %s", group_id, ids, error)
        for r in rows:
            r["FIT_FLAGS"] = PIPELINE_FLAGS["MEASUREMENT_ERROR"] | flags_extra
    return group_id, rows


def _fill_row(row, m, catalogue, i, zero_point):
    dec0 = catalogue["dec"][i]
    row["RA"] = catalogue["ra"][i] - m["du"] / 3600.0 / np.cos(np.radians(dec0))
    row["DEC"] = dec0 + m["dv"] / 3600.0
    cov = np.asarray(m["e_covariance"])
    flux = m["flux"]
    row.update(
        G1=m["e1"], G2=m["e2"], E1_VAR=cov[0, 0], E2_VAR=cov[1, 1], E1E2_COVAR=cov[0, 1],
        E_VAR=m["e_var"], SHEAR_WEIGHT=m["weight"], SHEAR_WEIGHT_KIDS=m["weight_kids"],
        RE=m["re"], DELTA_RA=m["du"], DELTA_DEC=m["dv"], FLUX=flux, FLUX_DISC=m["flux_disc"],
        FLUX_BULGE=m["flux_bulge"],
        MAGNITUDE=-2.5 * np.log10(flux) + zero_point if flux > 0 else np.nan,
        BULGE_FRAC=m["bulge_fraction"], SNR=m["snr"],
        CHI2=m["chi2"] / m["dof"] if m["dof"] > 0 else np.nan, DOF=m["dof"],
        CHI2_BKG=(m["chi2_background"] / m["dof_background"]
                  if m["dof_background"] > 0 else np.nan),
        DOF_BKG=m["dof_background"], GAL_PVALUE=m["ftest_pvalue"], ACCEPTANCE=m["acceptance"],
        G1_MAP=m["map"][0], G2_MAP=m["map"][1], RE_MAP=m["map"][2],
        LIKELIHOOD_CALLS=m["likelihood_calls"],
    )
    tau, ess = np.asarray(m["autocorrelation_time"]), np.asarray(m["effective_samples"])
    if tau.size >= 2:
        row.update(TAU_E1=tau[0], TAU_E2=tau[1], ESS_E1=ess[0], ESS_E2=ess[1])


def _read_catalogue(catalogue):
    """Object ids and positions from a table with OBJECT_ID and RA/DEC (degrees)."""
    names = {c.upper(): c for c in catalogue.colnames}
    for key in ("OBJECT_ID", "RA", "DEC"):
        if key not in names:
            raise InvalidArgumentError(f"catalogue: missing column {key}")
    ids = np.asarray(catalogue[names["OBJECT_ID"]], dtype=np.int64)
    ra = np.asarray(catalogue[names["RA"]], dtype=np.float64)
    dec = np.asarray(catalogue[names["DEC"]], dtype=np.float64)
    if len(np.unique(ids)) != len(ids):
        raise InvalidArgumentError("catalogue: OBJECT_ID values must be unique")
    if np.any(ids < 0):
        raise InvalidArgumentError("catalogue: OBJECT_ID values must be non-negative")
    if not (np.all(np.isfinite(ra)) and np.all(np.isfinite(dec))):
        raise InvalidArgumentError("catalogue: RA/DEC must be finite")
    return {"id": ids, "ra": ra, "dec": dec}


def measure_catalogue(exposures, psfs, catalogue, measure_config=None, config=None, workers=1,
                      bank=None, checkpoint=None, progress=True):
    """Measure every object of `catalogue` on `exposures`.

    Parameters
    ----------
    exposures : list of ExposureInput
    psfs : list of PSFInput
        One per exposure.
    catalogue : astropy.table.Table
        OBJECT_ID, RA, DEC (degrees).
    measure_config : MeasureConfig, optional
    config : PipelineConfig, optional
    workers : int
        Processes; results do not depend on it.
    bank : TemplateBank, optional
    checkpoint : path, optional
        JSON-lines file of finished groups: appended to, and read to resume.
    progress : bool
        Show a progress bar.

    Returns
    -------
    astropy.table.Table
        One row per input object, in input order.
    """
    config = config or PipelineConfig()
    config.validate()
    measure_config = measure_config or MeasureConfig()
    measure_config.validate()
    exposures, psfs = list(exposures), list(psfs)
    if not exposures:
        raise InvalidArgumentError("exposures: need at least one exposure")
    if len(psfs) != len(exposures):
        raise InvalidArgumentError(f"psfs: need one PSF per exposure ({len(exposures)}), "
                                   f"got {len(psfs)}")
    cat = _read_catalogue(catalogue)
    zero_point = float(np.mean([e.zero_point for e in exposures]))
    labels = friends_of_friends(cat["ra"], cat["dec"], config.r_friend)
    tasks = []
    for g in range(labels.max() + 1 if len(labels) else 0):
        members = np.flatnonzero(labels == g)
        if len(members) > config.max_group_size:
            # Too large to sample jointly: each member alone, the others masked by the
            # segmentation (if any), and flagged, instead of a run that does not finish.
            base = 1_000_000 * (g + 1)
            tasks += [(base + k, np.array([m]), PIPELINE_FLAGS["GROUP_TOO_LARGE"])
                      for k, m in enumerate(members)]
        else:
            tasks.append((g, members, 0))

    done = {}
    if checkpoint and os.path.exists(checkpoint):
        with open(checkpoint) as handle:
            for line in handle:
                if line.strip():
                    record = json.loads(line)
                    done[record["group"]] = record["rows"]
    todo = [t for t in tasks if t[0] not in done]

    _STATE.update(exposures=exposures, psfs=psfs, catalogue=cat, config=config,
                  measure_config=measure_config, bank=bank or TemplateBank(), convolvers={},
                  zero_point=zero_point,
                  factors=[e.electron_rate_factor(zero_point) for e in exposures])
    sink = open(checkpoint, "a") if checkpoint else None
    try:
        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), disable=not progress,
                   unit="group", desc="measuring")
        if workers > 1 and len(todo) > 1:
            context = multiprocessing.get_context("fork")
            with ProcessPoolExecutor(workers, mp_context=context) as pool:
                for group_id, rows in pool.map(_measure_one_group, todo, chunksize=4):
                    _record(done, sink, group_id, rows, bar)
        else:
            for task in todo:
                _record(done, sink, *_measure_one_group(task), bar)
        bar.close()
    finally:
        if sink:
            sink.close()
        _STATE.clear()

    by_id = {row["OBJECT_ID"]: row for rows in done.values() for row in rows}
    rows = [by_id[int(i)] for i in cat["id"]]
    return build_table(rows, {"pipeline": config.__dict__, "seed": measure_config.seed,
                              "map_only": measure_config.map_only})


def _record(done, sink, group_id, rows, bar):
    rows = [{k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()} for r in rows]
    done[group_id] = rows
    if sink:
        sink.write(json.dumps({"group": group_id, "rows": rows}) + "\n")
        sink.flush()
    bar.update(1)
