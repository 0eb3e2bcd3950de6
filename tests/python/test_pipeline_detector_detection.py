"""SEP detection on detector (multi-extension) exposures
(:mod:`lensmc.pipeline.detector_detection`).

A simulated 4 x 4 grid field on two sub-pixel-dithered exposures, each cut into 2 x 2
detectors with 12-pixel gaps (as in ``test_pipeline_detectors.py``): detection runs on each
of the 8 detectors with its own WCS, and the merged catalogue must hold every object away
from the gaps exactly once (seen on both exposures, so merged from 2 detections), at the
position the whole image gives (to half a pixel), and nothing twice. ``lensmc measure`` on
the two MEFs without ``--catalog`` detects that way and measures every detection.
"""

import numpy as np
import pytest
from astropy.table import Table

from lensmc.cli import main
from lensmc.pipeline import load_exposure
from lensmc.pipeline.detection import DetectionConfig, detect
from lensmc.pipeline.detector_detection import _merge, detect_detectors
from lensmc.pipeline.detectors import open_exposure_file
from lensmc.simulation import simulate_field
from pipeline_helpers import grid_config
from test_pipeline_detectors import GAP, _cut


@pytest.fixture(scope="module")
def mefs(tmp_path_factory):
    directory = tmp_path_factory.mktemp("mef_detection")
    result = simulate_field(grid_config(galaxies=16, stars=0, exposures=2), directory, seed=3)
    files = []
    for k, exposure in enumerate(result.exposures):
        image, weight = directory / f"exp{k}.fits", directory / f"exp{k}_weight.fits"
        boxes = _cut(exposure.image, image, GAP)
        _cut(exposure.weight, weight, GAP)
        files.append((image, weight))
    whole = load_exposure(result.exposures[0].image, weight=result.exposures[0].weight)
    return result, files, boxes, whole


def _separation(ra1, dec1, ra2, dec2):
    """Arcsec, small angles."""
    return np.hypot((ra1 - ra2) * np.cos(np.radians(dec1)), dec1 - dec2) * 3600.0


def _away_from_gaps(exposure, ra, dec, boxes, margin=15):
    x, y = exposure.wcs.world_to_pixel_values(np.asarray(ra), np.asarray(dec))
    return np.array([any(x0 + margin <= xi < x0 + w - margin and y0 + margin <= yi < y0 + h - margin
                         for x0, y0, w, h in boxes) for xi, yi in zip(x, y)])


def test_detectors_of_two_exposures_give_each_object_once(mefs):
    result, files, boxes, whole = mefs
    detectors = [d for image, weight in files for d in open_exposure_file(image, weight=weight)]
    assert len(detectors) == 8 and len({d.frame for d in detectors}) == 2
    catalogue = detect_detectors(detectors)
    assert len(catalogue) > 0 and list(catalogue["OBJECT_ID"]) == list(range(1, len(catalogue) + 1))
    # Nothing twice: no two objects of the catalogue closer than the match radius.
    ra, dec = np.asarray(catalogue["RA"]), np.asarray(catalogue["DEC"])
    for k in range(len(catalogue)):
        others = _separation(ra[k], dec[k], np.delete(ra, k), np.delete(dec, k))
        assert others.min() > DetectionConfig().match_radius
    # Every truth galaxy away from the gaps: one object, from the 2 exposures, at the
    # position the whole image's detection gives, to half a pixel (0.05"): each detector
    # has its own background mesh, which moves the isophotal centroids by ~0.2 pixel.
    truth = result.truth
    inside = _away_from_gaps(whole, truth["RA"], truth["DEC"], boxes)
    assert inside.sum() >= 8
    reference = detect([whole], DetectionConfig(image="first")).catalogue
    for t_ra, t_dec in zip(truth["RA"][inside], truth["DEC"][inside]):
        near = _separation(t_ra, t_dec, ra, dec) < 0.5
        assert near.sum() == 1
        [k] = np.flatnonzero(near)
        assert catalogue["NDETECT"][k] == 2
        [j] = np.flatnonzero(_separation(t_ra, t_dec, np.asarray(reference["RA"]),
                                         np.asarray(reference["DEC"])) < 0.5)
        assert _separation(ra[k], dec[k], reference["RA"][j], reference["DEC"][j]) < 0.05
    # The first exposure's detection of an object is the one kept (merge order).
    assert set(catalogue["DETECTOR"][_away_from_gaps(whole, ra, dec, boxes)]) <= {
        f"{files[0][0]}[DET{k}]" for k in range(1, 5)}


def test_merge_keeps_deblended_pairs_and_prefers_whole_segments():
    def part(source, ra, flags=0, a=1.0):
        n = len(ra)
        return Table({"RA": np.asarray(ra, float), "DEC": np.zeros(n), "FLUX": np.ones(n),
                      "FLUX_RADIUS": np.ones(n), "A": np.full(n, a), "B": np.ones(n),
                      "THETA": np.zeros(n), "NPIX": np.full(n, 9), "SEP_FLAGS": np.full(n, flags),
                      "X": np.zeros(n), "Y": np.zeros(n), "SOURCE": np.full(n, source),
                      "SCALE": np.full(n, 0.1), "DETECTOR": [f"d{source}"] * n})

    arcsec = 1 / 3600
    # Two objects 0.2" apart on one detector stay two; on another detector each is matched.
    merged = _merge([part(0, [0, 0.2 * arcsec]), part(1, [0.01 * arcsec, 0.21 * arcsec])], 0.3)
    assert len(merged) == 2 and list(merged["NDETECT"]) == [2, 2]
    assert list(merged["DETECTOR"]) == ["d0", "d0"]
    # A segment cut by its detector's edge (OBJ_TRUNC = 2) loses to a whole one, and is
    # matched within 3 semi-major axes (here 3 x 5 px x 0.1" = 1.5").
    merged = _merge([part(0, [1.0 * arcsec], flags=2, a=5.0), part(1, [0.0])], 0.3)
    assert len(merged) == 1 and merged["DETECTOR"][0] == "d1" and merged["NDETECT"][0] == 2
    assert len(_merge([part(0, [2.0 * arcsec], flags=2, a=5.0), part(1, [0.0])], 0.3)) == 2


def test_cli_detects_on_detector_exposures_and_measures_every_detection(mefs, tmp_path):
    result, files, _, _ = mefs
    output, detections = tmp_path / "shear.fits", tmp_path / "detections.fits"
    arguments = ["measure", "--psf", str(result.exposures[0].psf), "--fast", "--no-progress",
                 "--output", str(output), "--detections", str(detections)]
    for image, weight in files:
        arguments += ["--image", str(image), "--weight", str(weight)]
    assert main(arguments) == 0
    found, table = Table.read(detections), Table.read(output)
    assert len(found) >= 8 and list(table["OBJECT_ID"]) == list(found["OBJECT_ID"])
    # Objects away from the gaps are measured on both exposures.
    assert np.sum(table["NEXP"] == 2) >= 8
