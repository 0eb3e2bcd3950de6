"""Self-calibration inside the catalogue pipeline (``lensmc measure --calibrate self``).

After a group's ordinary fit, its fitted model is rendered on the group's stamps, K noise
realisations of it are fitted (:func:`lensmc.self_calibration.self_calibrate`) and the
SELFCAL_* columns of the members' rows are filled. Where the correction is not usable the
columns stay NaN (SELFCAL_NREAL holds the realisations that were measured) and the row gets
SELFCAL_FAILED, with the reason in the log; the ordinary columns are never touched.
"""

from __future__ import annotations

import logging
from typing import Any, Dict, List, Mapping, Sequence

from ..measure import MeasureConfig
from ..record import PIPELINE_FLAGS
from ..rendering import TemplateBank
from ..self_calibration import SelfcalStamp, self_calibrate, selfcal_columns

__all__ = ["fill_selfcal_rows"]

log = logging.getLogger(__name__)


def fill_selfcal_rows(stamps: Sequence[SelfcalStamp], ids: Sequence[int],
                      results: Sequence[Mapping[str, Any]], rows: List[Dict[str, Any]],
                      bank: TemplateBank, config: MeasureConfig, realisations: int) -> None:
    """Self-calibrate a measured group and fill its rows' SELFCAL_* columns in place.

    Parameters
    ----------
    stamps : sequence of SelfcalStamp
        The group's stamps as fitted, one per exposure used.
    ids : sequence of int
        Engine ids of the measured members, in row order (the first seeds the noise).
    results : sequence of dict
        Their engine results.
    rows : list of dict
        Their catalogue rows.
    bank : TemplateBank
    config : MeasureConfig
        The run's (its seed seeds the noise; the realisations stop at the MAP).
    realisations : int
    """
    failed = PIPELINE_FLAGS["SELFCAL_FAILED"]
    try:
        calibrations = self_calibrate(stamps, ids, results, bank, config, realisations)
    except Exception as error:  # a failed correction must not lose the ordinary fit
        log.warning("self-calibration of objects %s failed: %s", list(ids), error)
        for row in rows:
            row["FIT_FLAGS"] |= failed
        return
    for row, result in zip(rows, calibrations):
        row["SELFCAL_NREAL"] = int(result.realisations)
        if not result.ok:
            log.info("self-calibration of object %d: %s", row["OBJECT_ID"], result.reason)
            row["FIT_FLAGS"] |= failed
            continue
        row.update(selfcal_columns(result))
