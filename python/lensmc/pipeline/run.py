"""Measuring a catalogue on survey exposures: group, cut stamps, measure, collect.

The work is split by friend-of-friend group. Each group's random stream is seeded from
(seed, the group's first object id), so the catalogue is the same for any number of
workers and in any process. With a checkpoint file, finished groups are appended as they
complete and skipped when the run is started again, so an interrupted run resumes without
losing or duplicating rows; the checkpoint records a fingerprint of the inputs and settings
and refuses to resume a different run.

Per group and exposure (paper Sect. 2.4): the stamp side follows the object's size (at
least `size_factor` disc scale lengths, estimated from the half-light radius, plus the
group's extent; the template bank's sizes); the mask combines the user's mask and the
segments of other groups, dilated by one pixel; the local median background is subtracted
and the noise estimated after masking; the local WCS Jacobian comes from 9 points on a 0.3"
grid by least squares, in the tangent plane at the group centre; each exposure's own WCS
places the objects in its pixels, which carries the astrometric offsets between dithered
exposures; pixels are normalised to e-/s at the mean zero point.
"""

import hashlib
import json
import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Optional

import numpy as np
import sep
from tqdm import tqdm

from ..config import config_from_dict, config_to_dict
from ..errors import InvalidArgumentError
from ..measure import MEASUREMENT_FLAGS, Exposure, MeasureConfig, measure_group
from ..rendering import PSFConvolver, TemplateBank
from .catalogue import PIPELINE_FLAGS, build_chain_table, build_table, empty_row
from .grouping import friends_of_friends
from .inputs import ExposureInput, PSFInput, read_catalogue
from .local_wcs import local_jacobian
from .stamps import cut_stamp, dilate, window

__all__ = ["PipelineConfig", "measure_catalogue", "measure_config_to_dict",
           "measure_config_from_dict"]

log = logging.getLogger(__name__)

#: Stamp sides the pipeline chooses from (the paper's model sizes, 3.2" to 38.4" at 0.1").
STAMP_SIZES = (32, 48, 64, 96, 128, 192, 256, 384)
#: Version of the checkpoint format.
CHECKPOINT_VERSION = 2
#: Output columns that must be finite in a row without flags.
_KEY_COLUMNS = ("G1", "G2", "E_VAR", "RE", "FLUX", "SNR", "SHEAR_WEIGHT", "SHEAR_WEIGHT_KIDS")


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
    """

    r_friend: float = 1.0
    max_group_size: int = 5
    noise: str = "background"
    min_stamp: int = 64
    size_factor: float = 18.0
    jacobian_grid: float = 0.3
    pixel_scale: Optional[float] = None

    def validate(self):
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


# The schema-driven serialisation, under the names this module has always exported.
measure_config_to_dict = config_to_dict
measure_config_from_dict = config_from_dict


# Per-process state: set before the workers fork, so they share the inputs copy-on-write.
_STATE = {}


#: Exponential disc: the radii holding 50% and 90% of the light, in scale lengths.
DISC_RADII = (1.678, 3.890)
#: Circularised sizes under-estimate the semi-major scale length of inclined or
#: bulge-dominated galaxies; this factor would size stamps for more (1: none, since the
#: light beyond the stamps' 9 r_e radius is well under 1% even at twice the estimate).
SIZE_MARGIN = 1.0
#: Below this aperture signal-to-noise ratio light radii are noise: the stamp keeps its
#: minimum size (faint objects are small).
SIZE_MIN_SNR = 10.0
_SIZE_FLAGS_REJECTED = int(sep.APER_ALLMASKED) | int(sep.APER_NONPOSITIVE)


def _psf_radii(psf):
    """The PSF image's 50% and 90% light radii in native pixels (cached on the PSFInput)."""
    cached = getattr(psf, "_radii", None)
    if cached is not None:
        return cached
    radii = np.array([1.0, 3.0])
    if psf.image is not None:
        ny, nx = psf.image.shape
        cx, cy = psf.centre if psf.centre is not None else (0.5 * (nx - 1), 0.5 * (ny - 1))
        try:
            value, _ = sep.flux_radius(np.ascontiguousarray(psf.image), np.array([cx]),
                                       np.array([cy]), np.array([0.5 * min(nx, ny) - 1]),
                                       np.array([0.5, 0.9]), subpix=5)
            if np.all(np.isfinite(value[0])) and np.all(value[0] > 0):
                radii = value[0] / psf.oversampling
        except Exception:  # a PSF SEP cannot measure: assume about a pixel
            pass
    psf._radii = radii
    return radii


def _re_from_radii(radii, psf_radii):
    """Disc scale length (pixels) from measured 50%/90% light radii, PSF removed."""
    radii = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    estimates = [np.sqrt(max(r**2 - p**2, 0.0)) / k
                 for r, p, k in zip(radii, psf_radii, DISC_RADII) if np.isfinite(r)]
    return SIZE_MARGIN * max(estimates) if estimates else None


def _size_from_image(exposure, x, y, segments, psf_radii, half, extent=0.0):
    """Disc scale length (pixels) from SEP's 50% and 90% light radii around (x, y), in
    apertures of 1.5 r_90, neighbours and bad pixels masked, less the group's `extent`
    (members' distance from the centre, pixels); None if it fails."""
    ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
    x0, y0 = ix - half, iy - half
    sub = window(exposure.image, x0, y0, 2 * half, np.nan) - exposure.bias
    bad = ~np.isfinite(sub)
    if exposure.mask is not None:
        bad |= window(exposure.mask, x0, y0, 2 * half, False)
    if exposure.weight is not None:
        bad |= window(exposure.weight, x0, y0, 2 * half, 0.0) <= 0
    if exposure.segmentation is not None:
        seg = window(exposure.segmentation, x0, y0, 2 * half, 0)
        bad |= dilate((seg != 0) & ~np.isin(seg, sorted(segments)))
    if (~bad).sum() <= 16:
        return None
    good = sub[~bad]
    centre = np.median(good)
    noise = 1.4826 * np.median(np.abs(good - centre))
    data = np.ascontiguousarray(np.where(bad, 0.0, sub - centre))
    radius, radii = 16.0, None
    position = (np.array([x - x0]), np.array([y - y0]))
    try:
        for _ in range(3):
            value, flag = sep.flux_radius(data, *position, np.array([radius]),
                                          np.array([0.5, 0.9]), mask=bad, subpix=5)
            radii = value[0]
            if flag[0] & _SIZE_FLAGS_REJECTED or not np.all(np.isfinite(radii)) \
                    or np.any(radii <= 0):
                return None
            radius = float(np.clip(1.5 * radii[1], 10.0, half - 1.0))
        flux, error, _ = sep.sum_circle(data, *position, radius, err=max(noise, 1e-30),
                                        mask=bad, subpix=5)
    except Exception:  # a failed size estimate just keeps the minimum stamp
        return None
    if not (np.isfinite(flux[0]) and flux[0] >= SIZE_MIN_SNR * error[0]):
        return None
    return _re_from_radii(np.maximum(radii - extent, 0.5 * radii), psf_radii)


def _choose_stamp(exposure, psf, x, y, extent_pixels, segments, sizes, config):
    """Stamp side: at least min_stamp, size_factor r_e plus the group's extent (r_e, the
    larger of the estimates from SEP's light radii in the image and from the catalogue's
    FLUX_RADIUS if any), and the PSF image (plus margins); rounded up to STAMP_SIZES."""
    psf_radii = _psf_radii(psf)
    sizes = np.asarray(sizes, dtype=np.float64)
    estimates = [_size_from_image(exposure, x, y, segments, psf_radii, config.min_stamp,
                                  extent_pixels)]
    if np.any(np.isfinite(sizes) & (sizes > 0)):
        estimates.append(_re_from_radii([np.nanmax(sizes)], psf_radii))
    estimates = [e for e in estimates if e is not None and np.isfinite(e)]
    re = max(estimates) if estimates else None
    n = config.min_stamp
    if re is not None and np.isfinite(re):
        n = max(n, int(np.ceil(config.size_factor * re + 2 * extent_pixels + 8)))
    # Every member keeps a margin of the PSF's size (at least half the minimum stamp)
    # to the stamp's edges, and the stamp holds the PSF image.
    psf_side = 0 if psf.image is None else int(np.ceil(max(psf.image.shape) / psf.oversampling))
    n = max(n, psf_side, int(np.ceil(2 * extent_pixels + max(psf_side, config.min_stamp // 2))))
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


def _engine_id(object_id):
    """The engine seeds from unsigned ids: negative catalogue ids (Euclid's) wrap modulo 2^64."""
    return int(object_id) % (1 << 64)


def _measure_one_group(task):
    """Measure one group; returns (task id, rows, chains) and never raises."""
    task_id, group_id, group_size, members, flags_extra = task
    exposures, psfs, cat = _STATE["exposures"], _STATE["psfs"], _STATE["catalogue"]
    config, measure_config = _STATE["config"], _STATE["measure_config"]
    ids = [int(cat["id"][i]) for i in members]
    rows = [empty_row(i, group_id, group_size) for i in ids]
    chains = {}
    try:
        ra = cat["ra"][members]
        dec = cat["dec"][members]
        if not (np.all(np.isfinite(ra)) and np.all(np.isfinite(dec))):
            for r in rows:
                r["FIT_FLAGS"] = PIPELINE_FLAGS["OFF_IMAGE"] | flags_extra
            return task_id, rows, chains
        ra0 = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(ra))))) % 360.0)
        dec0 = float(np.mean(dec))
        stamps, unmasked, covered, n = [], [], 0, None
        for e, (exposure, psf) in enumerate(zip(exposures, psfs)):
            xs, ys = (np.atleast_1d(np.asarray(v, dtype=np.float64))
                      for v in exposure.wcs.world_to_pixel_values(ra, dec))
            xc, yc = (float(v) for v in exposure.wcs.world_to_pixel_values(ra0, dec0))
            ny, nx = exposure.image.shape
            if not (np.isfinite(xc) and np.isfinite(yc)
                    and -0.5 <= xc < nx - 0.5 and -0.5 <= yc < ny - 0.5):
                continue
            covered += 1
            segments = set()
            if exposure.segmentation is not None:
                for x, y in zip(xs, ys):
                    ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
                    if 0 <= ix < nx and 0 <= iy < ny and exposure.segmentation[iy, ix] != 0:
                        segments.add(int(exposure.segmentation[iy, ix]))
            if n is None:
                extent = float(np.max(np.hypot(xs - xc, ys - yc)))
                n = _choose_stamp(exposure, psf, xc, yc, extent, segments,
                                  cat["size"][members], config)
            stamp = cut_stamp(exposure, xc, yc, n, segments, _STATE["factors"][e], config.noise)
            if stamp is None:
                continue
            scale = config.pixel_scale or exposure.pixel_scale
            jacobian, _ = local_jacobian(exposure.wcs, xc, yc, ra0, dec0,
                                         grid=config.jacobian_grid, pixel_scale=scale)
            # Member positions in the stamp from this exposure's own WCS: they carry the
            # astrometric offsets between (dithered) exposures.
            positions = np.column_stack([xs - stamp.origin[0], ys - stamp.origin[1]])
            stamps.append(Exposure(stamp.data, stamp.weight, _convolver(e, n, psf, xc, yc),
                                   jacobian, positions))
            unmasked.append(stamp.unmasked_fraction)
        if covered == 0 or not stamps:
            flag = PIPELINE_FLAGS["OFF_IMAGE"] if covered == 0 else MEASUREMENT_FLAGS["NO_DATA"]
            for r in rows:
                r["FIT_FLAGS"] = flag | flags_extra
                r["STAMP_SIZE"] = n or 0
            return task_id, rows, chains
        results = measure_group(stamps, [_engine_id(i) for i in ids], _STATE["bank"],
                                measure_config)
        for r, m, i in zip(rows, results, members):
            _fill_row(r, m, cat, i, _STATE["zero_point"])
            r["NEXP"] = len(stamps)
            r["STAMP_SIZE"] = n
            r["UNMASKED_FRACTION"] = float(np.mean(unmasked))
            r["FIT_FLAGS"] |= int(m["flags"]) | flags_extra
            if len(stamps) < len(exposures):
                r["FIT_FLAGS"] |= PIPELINE_FLAGS["PARTIAL_COVERAGE"]
            if r["FIT_FLAGS"] == 0 and not all(np.isfinite(r[k]) for k in _KEY_COLUMNS):
                r["FIT_FLAGS"] |= MEASUREMENT_FLAGS["NON_FINITE"]
            if measure_config.keep_chain:
                chain = np.asarray(m["chain"], dtype=np.float64)
                if chain.size:
                    chains[r["OBJECT_ID"]] = chain
    except Exception as error:  # one bad group must not stop the catalogue
        log.warning("group %d (objects %s) failed: %s", group_id, ids, error)
        for r in rows:
            r["FIT_FLAGS"] = PIPELINE_FLAGS["MEASUREMENT_ERROR"] | flags_extra
        chains = {}
    return task_id, rows, chains


def _fill_row(row, m, catalogue, i, zero_point):
    dec0 = catalogue["dec"][i]
    row["RA"] = (catalogue["ra"][i] - m["du"] / 3600.0 / np.cos(np.radians(dec0))) % 360.0
    row["DEC"] = dec0 + m["dv"] / 3600.0
    cov = np.asarray(m["e_covariance"])
    flux = m["flux"]
    positive = bool(np.isfinite(flux) and flux > 0)
    row.update(
        G1=m["e1"], G2=m["e2"], E1_VAR=cov[0, 0], E2_VAR=cov[1, 1], E1E2_COVAR=cov[0, 1],
        E_VAR=m["e_var"], SHEAR_WEIGHT=m["weight"], SHEAR_WEIGHT_KIDS=m["weight_kids"],
        RE=m["re"], DELTA_RA=m["du"], DELTA_DEC=m["dv"], FLUX=flux, FLUX_DISC=m["flux_disc"],
        FLUX_BULGE=m["flux_bulge"],
        MAGNITUDE=-2.5 * np.log10(flux) + zero_point if positive else np.nan,
        BULGE_FRAC=m["bulge_fraction"], SNR=m["snr"],
        CHI2=m["chi2"] / m["dof"] if m["dof"] > 0 else np.nan, DOF=m["dof"],
        CHI2_BKG=(m["chi2_background"] / m["dof_background"]
                  if m["dof_background"] > 0 else np.nan),
        DOF_BKG=m["dof_background"], GAL_PVALUE=m["ftest_pvalue"], ACCEPTANCE=m["acceptance"],
        G1_MAP=m["map"][0], G2_MAP=m["map"][1], RE_MAP=m["map"][2],
        LIKELIHOOD_CALLS=m["likelihood_calls"],
    )
    if not positive:
        row["FIT_FLAGS"] |= PIPELINE_FLAGS["NO_FLUX"]
    tau, ess = np.asarray(m["autocorrelation_time"]), np.asarray(m["effective_samples"])
    if tau.size >= 2:
        row.update(TAU_E1=tau[0], TAU_E2=tau[1], ESS_E1=ess[0], ESS_E2=ess[1])


def _tasks(cat, config):
    """(task id, group id, group size, members, extra flags) in catalogue order."""
    labels = friends_of_friends(cat["ra"], cat["dec"], config.r_friend)
    tasks = []
    if not len(labels):
        return tasks
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    for members in np.split(order, bounds):
        g = int(labels[members[0]])
        if len(members) > config.max_group_size:
            # Too large to sample jointly: each member alone, the others masked by the
            # segmentation (if any), and flagged, instead of a run that does not finish.
            tasks += [(len(tasks) + k, g, len(members), np.array([m]),
                       PIPELINE_FLAGS["GROUP_TOO_LARGE"]) for k, m in enumerate(members)]
        else:
            tasks.append((len(tasks), g, len(members), members, 0))
    return tasks


def _fingerprint(exposures, psfs, cat, config, measure_config):
    """A digest of everything that determines the rows: inputs, settings and seed."""
    digest = hashlib.sha256()
    summary = {"pipeline": config.__dict__, "measure": measure_config_to_dict(measure_config),
               "exposures": [(e.name, e.image.shape, e.zero_point, e.gain, e.exposure_time,
                              e.bias) for e in exposures],
               "psfs": [(p.name, p.oversampling, p.centre,
                         None if p.image is None else p.image.shape) for p in psfs]}
    digest.update(json.dumps(summary, sort_keys=True, default=str).encode())
    for key in ("id", "ra", "dec", "size"):
        digest.update(np.ascontiguousarray(cat[key]).tobytes())
    for e in exposures:
        for array in (e.image, e.weight, e.mask, e.segmentation):
            digest.update(b"-" if array is None else np.ascontiguousarray(array).tobytes())
    for p in psfs:
        if p.image is not None:
            digest.update(p.image.tobytes())
    return digest.hexdigest()


def _read_checkpoint(path, fingerprint, task_ids):
    """Finished tasks from a checkpoint file, rewritten without any torn last line."""
    done = {}
    if not os.path.exists(path) or os.path.getsize(path) == 0:
        return done
    with open(path) as handle:
        lines = handle.read().split("\n")
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError:
        header = {}
    if header.get("lensmc_checkpoint") != CHECKPOINT_VERSION:
        raise InvalidArgumentError(f"checkpoint {path}: not a lensmc checkpoint (version "
                                   f"{CHECKPOINT_VERSION}); remove it or choose another file")
    if header.get("fingerprint") != fingerprint:
        raise InvalidArgumentError(f"checkpoint {path}: written for other inputs or settings; "
                                   f"remove it to start again")
    kept = [lines[0]]
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            task = int(record["task"])
            rows, chains = record["rows"], record.get("chains", {})
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            log.warning("checkpoint %s: ignoring unreadable line %d (an interrupted write)",
                        path, number)
            continue
        if task in task_ids and task not in done:
            done[task] = (rows, {int(k): np.asarray(v, dtype=np.float64)
                                 for k, v in chains.items()})
            kept.append(line)
    temporary = f"{path}.tmp{os.getpid()}"
    with open(temporary, "w") as handle:
        handle.write("\n".join(kept) + "\n")
    os.replace(temporary, path)
    return done


def _record(done, sink, task_id, rows, chains, bar):
    rows = [{k: (v.item() if hasattr(v, "item") else v) for k, v in r.items()} for r in rows]
    done[task_id] = (rows, chains)
    if sink:
        record = {"task": task_id, "rows": rows}
        if chains:
            record["chains"] = {str(k): np.asarray(v).tolist() for k, v in chains.items()}
        sink.write(json.dumps(record) + "\n")
        sink.flush()
    bar.update(1)


def measure_catalogue(exposures, psfs, catalogue, measure_config=None, config=None, workers=1,
                      bank=None, checkpoint=None, progress=True, return_chains=False):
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
        Processes; results do not depend on it.
    bank : TemplateBank, optional
    checkpoint : path, optional
        JSON-lines file of finished groups: appended to, and read to resume.
    progress : bool
        Show a progress bar.
    return_chains : bool
        Keep the MCMC chains and return them as a second table.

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
        if not isinstance(p, PSFInput):
            raise InvalidArgumentError(f"psfs[{k}]: expected a PSFInput")
    if not (int(workers) == workers and workers >= 1):
        raise InvalidArgumentError(f"workers: must be a positive integer, got {workers!r}")
    workers = int(workers)
    cat = read_catalogue(catalogue, wcs=exposures[0].wcs)
    zero_point = float(np.mean([e.zero_point for e in exposures]))
    tasks = _tasks(cat, config)

    done = {}
    if checkpoint:
        checkpoint = str(checkpoint)
        fingerprint = _fingerprint(exposures, psfs, cat, config, measure_config)
        done = _read_checkpoint(checkpoint, fingerprint, {t[0] for t in tasks})
        if not done:
            with open(checkpoint, "w") as handle:
                handle.write(json.dumps({"lensmc_checkpoint": CHECKPOINT_VERSION,
                                         "fingerprint": fingerprint}) + "\n")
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
            chunk = max(1, min(8, len(todo) // (4 * workers)))
            with ProcessPoolExecutor(workers, mp_context=context) as pool:
                for result in pool.map(_measure_one_group, todo, chunksize=chunk):
                    _record(done, sink, *result, bar)
        else:
            for task in todo:
                _record(done, sink, *_measure_one_group(task), bar)
        bar.close()
    finally:
        if sink:
            sink.close()
        _STATE.clear()

    by_id, chains = {}, {}
    for rows, task_chains in done.values():
        for row in rows:
            by_id[row["OBJECT_ID"]] = row
        chains.update(task_chains)
    rows = [by_id[int(i)] for i in cat["id"]]
    summary = {"pipeline": config.__dict__, "measure": measure_config_to_dict(measure_config),
               "zero_point": zero_point, "exposures": [e.name for e in exposures]}
    table = build_table(rows, summary)
    table.meta["ZP"] = zero_point
    if return_chains:
        return table, build_chain_table(chains, cat["id"])
    return table
