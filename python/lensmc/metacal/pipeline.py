"""Metacalibration inside the catalogue pipeline (``lensmc measure --calibrate metacal``).

After a group's ordinary fit, its stamps (data, weights, the exposure's PSF image at the
group, local Jacobians, member positions) are metacalibrated with the run's
:class:`~lensmc.MeasureConfig` (:func:`.metacal_group`), and the METACAL_* columns of the
members' rows are filled. Where the response cannot be measured the columns stay NaN and
the row gets METACAL_FAILED, with the reason in the log; the ordinary columns are never
touched.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..measure import MeasureConfig
from ..record import PIPELINE_FLAGS
from ..rendering import TemplateBank
from .reconvolution import MetacalConfig
from .response import MetacalResult, MetacalStamp, metacal_group

__all__ = ["StampSource", "metacal_columns", "fill_metacal_rows"]

log = logging.getLogger(__name__)


@dataclass
class StampSource:
    """What a group's stamp in one exposure was made of, for metacal.

    Attributes
    ----------
    data, weight : numpy.ndarray
        The stamp as the engine got it (e-/s, inverse variance).
    psf : Any
        The exposure's PSF model (a PSFInput or PSFModel).
    x, y : float
        The group's centre in the exposure, 0-based pixels (where the PSF is evaluated).
    jacobian : numpy.ndarray
    positions : numpy.ndarray
    """

    data: np.ndarray
    weight: np.ndarray
    psf: Any
    x: float
    y: float
    jacobian: np.ndarray
    positions: np.ndarray


def _stamp(source: StampSource) -> MetacalStamp:
    psf = source.psf
    if not getattr(psf, "pixel_response", True):
        raise ValueError(f"{psf.name}: the PSF model includes the pixel response; metacal "
                         f"needs the optical PSF alone")
    image = psf.image if not psf.varies else psf.at(source.x, source.y)
    image = np.asarray(image, dtype=np.float64)
    return MetacalStamp(source.data, source.weight, image / image.sum(), source.jacobian,
                        source.positions, psf.oversampling, psf.centre)


def metacal_columns(result: MetacalResult) -> Dict[str, float]:
    """The METACAL_* column values of one object's result."""
    return {"METACAL_G1": float(result.e[0]), "METACAL_G2": float(result.e[1]),
            "METACAL_R11": float(result.R[0, 0]), "METACAL_R12": float(result.R[0, 1]),
            "METACAL_R21": float(result.R[1, 0]), "METACAL_R22": float(result.R[1, 1]),
            "METACAL_PSF_FWHM": float(result.fwhm)}


def fill_metacal_rows(sources: Sequence[StampSource], ids: Sequence[int],
                      rows: List[Dict[str, Any]], bank: TemplateBank, config: MeasureConfig,
                      metacal: Optional[MetacalConfig] = None) -> None:
    """Metacalibrate a measured group and fill its rows' METACAL_* columns in place.

    Parameters
    ----------
    sources : sequence of StampSource
        The group's stamps, one per exposure used.
    ids : sequence of int
        Engine ids of the measured members, in row order.
    rows : list of dict
        Their catalogue rows.
    bank : TemplateBank
    config : MeasureConfig
    metacal : MetacalConfig, optional
    """
    failed = PIPELINE_FLAGS["METACAL_FAILED"]
    try:
        results = metacal_group([_stamp(s) for s in sources], ids, bank, config, metacal)
    except Exception as error:  # a failed response must not lose the ordinary fit
        log.warning("metacal of objects %s failed: %s", list(ids), error)
        for row in rows:
            row["FIT_FLAGS"] |= failed
        return
    for row, result in zip(rows, results):
        if not result.ok:
            log.info("metacal of object %d: %s", row["OBJECT_ID"], result.reason)
            row["FIT_FLAGS"] |= failed
            continue
        values = metacal_columns(result)
        if not all(np.isfinite(v) for v in values.values()):
            row["FIT_FLAGS"] |= failed
        row.update(values)
