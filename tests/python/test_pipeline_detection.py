"""Detection and segmentation with SEP (:mod:`lensmc.pipeline.detection`), and measuring on the
detected catalogue.
"""

import numpy as np
import pytest

from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import DetectionConfig, detect, detect_and_segment, remap_segmentation
from pipeline_helpers import ERROR, NO_DATA, OFF_IMAGE, measure


def test_detection_finds_the_objects_and_segments_them(field):
    result, exposures, _, _ = field
    truth = result.truth
    found = detect(exposures)
    table = found.catalogue
    assert len(table) == len(truth)
    for name in ("OBJECT_ID", "X", "Y", "RA", "DEC", "FLUX", "FLUX_RADIUS"):
        assert name in table.colnames
    # Every object found within 0.15" of its true position.
    distance = np.hypot((table["RA"][:, None] - truth["RA"][None, :])
                        * np.cos(np.radians(truth["DEC"][None, :])),
                        table["DEC"][:, None] - truth["DEC"][None, :]) * 3600
    assert np.all(distance.min(axis=1) < 0.15) and np.all(distance.min(axis=0) < 0.15)
    # The segment under each detection is its own id.
    seg = found.segmentation
    ix, iy = np.rint(table["X"]).astype(int), np.rint(table["Y"]).astype(int)
    np.testing.assert_array_equal(seg[iy, ix], table["OBJECT_ID"])
    # Remapped to the dithered exposure, each object's segment sits under its position there.
    remapped = remap_segmentation(seg, exposures[0], exposures[1])
    x1, y1 = exposures[1].wcs.world_to_pixel_values(table["RA"], table["DEC"])
    np.testing.assert_array_equal(remapped[np.rint(y1).astype(int), np.rint(x1).astype(int)],
                                  table["OBJECT_ID"])
    # Thresholds are configurable: a very high one finds only the brightest.
    bright = detect(exposures, DetectionConfig(threshold=40.0)).catalogue
    assert 0 < len(bright) < len(table)
    with pytest.raises(InvalidArgumentError, match="detection.threshold"):
        detect(exposures, DetectionConfig(threshold=-1.0))


def test_detected_catalogue_measures_like_the_truth_catalogue(field, bank):
    result, exposures, psfs, catalogue = field
    detections, segmented = detect_and_segment(exposures)
    assert all(e.segmentation is not None for e in segmented)
    table = measure(field, bank, catalogue=detections, exposures=segmented)
    assert len(table) == len(detections)
    assert not np.any(table["FIT_FLAGS"] & (ERROR | NO_DATA | OFF_IMAGE))
    truth = result.truth
    galaxies = ~truth["IS_STAR"]
    order = [int(np.argmin(np.hypot(detections["RA"] - r, detections["DEC"] - d)))
             for r, d in zip(truth["RA"][galaxies], truth["DEC"][galaxies])]
    e_true = truth["E1_SHEARED"][galaxies] + 1j * truth["E2_SHEARED"][galaxies]
    e_measured = table["G1"][order] + 1j * table["G2"][order]
    assert np.max(np.abs(e_measured - e_true)) < 0.1
