"""SEP detection on exposures delivered as detectors (multi-extension files).

Each detector (image HDU, with its own WCS) is detected on its own, with :func:`.detection.detect`
on its pixels alone, so no more than one detector is held in memory at a time and nothing is
resampled across gaps. The detections of every detector of every exposure are then merged
into one sky catalogue: an object seen on two detectors or exposures (dithered exposures,
or an object cut by a detector edge) is kept once.

Merging is greedy in a fixed order, so the catalogue does not depend on anything but the
inputs: detections whose segment is whole (SEP's OBJ_TRUNC not set) come first, then in the
order of the exposures and detectors, then of SEP's rows. Each detection kept takes, of
every other detector, the nearest detection not yet taken within the match radius, as the
same object: ``match_radius`` (arcsec),
widened for a detection cut by its detector's edge to 3 times its semi-major axis (its
centroid is off the object's centre by up to its extent). Two detections of one detector are
never merged: SEP's deblending has already decided that they are two objects.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, List, Sequence

import numpy as np
import sep
from astropy.table import Table
from scipy.spatial import cKDTree

from ..errors import InvalidArgumentError
from .detection import DetectionConfig, detect
from .inputs import ExposureInput

__all__ = ["detect_detectors", "TRUNCATED_RADIUS_FACTOR"]

#: A detection cut by its detector's edge matches within this many semi-major axes.
TRUNCATED_RADIUS_FACTOR = 3.0


def _in_memory(exposure: ExposureInput) -> ExposureInput:
    """The detector with its maps read whole (one detector: bounded by the detector)."""
    def read(array: Any) -> Any:
        return None if array is None else np.asarray(array)

    return dataclasses.replace(exposure, image=read(exposure.image),
                               weight=read(exposure.weight), rms=read(exposure.rms),
                               mask=read(exposure.mask), segmentation=None)


def _pixel_scale(exposure: ExposureInput, x: float, y: float) -> float:
    """Arcsec per pixel of the detector at (x, y), from its WCS (the square root of the
    local Jacobian's determinant)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ra, dec = exposure.wcs.pixel_to_world_values(np.array([x, x + 1.0, x]),
                                                     np.array([y, y, y + 1.0]))
    ra, dec = np.radians(np.asarray(ra)), np.radians(np.asarray(dec))
    dx = np.array([(ra[1] - ra[0]) * np.cos(dec[0]), dec[1] - dec[0]])
    dy = np.array([(ra[2] - ra[0]) * np.cos(dec[0]), dec[2] - dec[0]])
    return float(np.degrees(np.sqrt(abs(dx[0] * dy[1] - dx[1] * dy[0]))) * 3600.0)


def _unit_vectors(ra: np.ndarray, dec: np.ndarray) -> np.ndarray:
    r, d = np.radians(ra), np.radians(dec)
    return np.column_stack([np.cos(d) * np.cos(r), np.cos(d) * np.sin(r), np.sin(d)])


def _chord(arcsec: np.ndarray) -> np.ndarray:
    """The chord on the unit sphere of an angle in arcsec."""
    return 2.0 * np.sin(np.radians(np.asarray(arcsec) / 3600.0) / 2.0)


def detect_detectors(exposures: Sequence[ExposureInput],
                     config: DetectionConfig | None = None) -> Table:
    """Detect on every detector of every exposure and merge into one sky catalogue.

    Parameters
    ----------
    exposures : sequence of ExposureInput
        One per detector (as :func:`~.detectors.open_exposure_file` gives them); detectors
        of one exposure share a ``frame``.
    config : DetectionConfig, optional
        SEP's settings (``image`` is not used: each detector is detected alone) and the
        ``match_radius``.

    Returns
    -------
    astropy.table.Table
        One row per object: OBJECT_ID (1, 2, ... in the merge order of the kept
        detections: exposure, detector, SEP row), RA, DEC (degrees), FLUX (e-/s),
        FLUX_RADIUS, A, B (pixels of its detector), THETA, NPIX, SEP_FLAGS, DETECTOR (the
        detector's name), DET_X, DET_Y (0-based pixels of that detector) and NDETECT (the
        detections merged into it).
    """
    config = config or DetectionConfig()
    config.validate()
    exposures = list(exposures)
    if not exposures:
        raise InvalidArgumentError("exposures: need at least one exposure")
    single = dataclasses.replace(config, image="first")
    parts: List[Table] = []
    for k, exposure in enumerate(exposures):
        found = detect([_in_memory(exposure)], single).catalogue
        found["SOURCE"] = np.full(len(found), k, dtype=np.int64)
        found["DETECTOR"] = np.array([exposure.name or str(k)] * len(found), dtype=str)
        scale = _pixel_scale(exposure, *(np.asarray(exposure.image.shape[::-1]) / 2.0))
        found["SCALE"] = np.full(len(found), scale)
        parts.append(found)
    table = _merge(parts, float(config.match_radius))
    table.meta.update({"DETIMAGE": "detectors", "DETTHRSH": config.threshold,
                       "DETMINAR": config.min_area, "DEBLNTHR": config.deblend_nthresh,
                       "DEBLCONT": config.deblend_cont, "FLUXUNIT": "e-/s",
                       "MATCHRAD": config.match_radius, "NDETECTR": len(exposures)})
    return table


def _merge(parts: Sequence[Table], match_radius: float) -> Table:
    """The detections of `parts` (one table per detector) merged as the module says."""
    columns = ("RA", "DEC", "FLUX", "FLUX_RADIUS", "A", "B", "THETA", "NPIX", "SEP_FLAGS",
               "X", "Y", "SOURCE", "SCALE")
    values = {c: np.concatenate([np.asarray(p[c]) for p in parts]) if parts else np.zeros(0)
              for c in columns}
    names = np.concatenate([np.asarray(p["DETECTOR"], dtype=object) for p in parts]) \
        if parts else np.zeros(0, dtype=object)
    n = len(values["RA"])
    source = values["SOURCE"].astype(np.int64)
    truncated = (values["SEP_FLAGS"].astype(np.int64) & sep.OBJ_TRUNC) != 0
    radius = np.where(truncated,
                      np.maximum(match_radius, TRUNCATED_RADIUS_FACTOR * values["A"]
                                 * values["SCALE"]), match_radius)
    # Whole segments first, then exposure/detector order, then SEP's row (a stable sort).
    order = np.lexsort((np.arange(n), source, truncated))
    owner = np.full(n, -1, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    if n:
        xyz = _unit_vectors(values["RA"], values["DEC"])
        tree = cKDTree(xyz)
        widest = float(_chord(radius.max()))
        for i in order:
            if owner[i] >= 0:
                continue
            owner[i] = i
            count[i] = 1
            # The nearest unclaimed detection of each other detector within reach.
            nearest = {}
            for j in tree.query_ball_point(xyz[i], widest):
                if owner[j] >= 0 or source[j] == source[i]:
                    continue
                distance = float(np.linalg.norm(xyz[j] - xyz[i]))
                if distance <= _chord(max(radius[i], radius[j])) and \
                        (source[j] not in nearest or distance < nearest[source[j]][0]):
                    nearest[source[j]] = (distance, j)
            for _, j in nearest.values():
                owner[j] = i
                count[i] += 1
    kept = np.flatnonzero(owner == np.arange(n))  # in catalogue order: source, then row
    table = Table()
    table["OBJECT_ID"] = np.arange(1, len(kept) + 1, dtype=np.int64)
    for column, unit in (("RA", "deg"), ("DEC", "deg"), ("FLUX", None), ("FLUX_RADIUS", "pix"),
                         ("A", "pix"), ("B", "pix"), ("THETA", "rad")):
        table[column] = np.asarray(values[column][kept], dtype=np.float64)
        if unit:
            table[column].unit = unit
    table["NPIX"] = values["NPIX"][kept].astype(np.int64)
    table["SEP_FLAGS"] = values["SEP_FLAGS"][kept].astype(np.int64)
    table["DETECTOR"] = np.array([str(x) for x in names[kept]], dtype=str)
    table["DET_X"] = np.asarray(values["X"][kept], dtype=np.float64)
    table["DET_Y"] = np.asarray(values["Y"][kept], dtype=np.float64)
    table["NDETECT"] = count[kept]
    return table
