"""Light footprints, footprint grouping and footprint masks (:mod:`lensmc.pipeline.footprints`,
:func:`lensmc.pipeline.grouping.footprint_groups`, :func:`lensmc.pipeline.stamps.footprint_mask`),
and a pair scene on which grouping by footprint beats the 1" friend-of-friend grouping.
"""

import numpy as np
import pytest

from lensmc.calibration.matching import match_catalogues
from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import PipelineConfig, friends_of_friends, load_psf, measure_catalogue
from lensmc.pipeline.detection import detect_and_segment
from lensmc.pipeline.footprints import catalogue_footprints
from lensmc.pipeline.grouping import footprint_groups, footprint_radii
from lensmc.pipeline.stamps import footprint_mask
from lensmc.pipeline.tasks import build_tasks
from pipeline_helpers import fast, paint

ARCSEC = 1.0 / 3600.0


def test_footprint_radius_is_where_the_exponential_profile_meets_the_threshold():
    flux, r50, noise, threshold = np.array([100.0, 5.0]), np.array([4.0, 2.0]), 0.02, 0.5
    radius = footprint_radii(flux, r50, noise, threshold, max_radius=1e3)
    h = r50 / 1.678
    brightness = flux / (2 * np.pi * h**2) * np.exp(-radius / h)
    np.testing.assert_allclose(brightness, threshold * noise, rtol=1e-12)
    # Brighter or lower threshold: larger; capped; unknown flux or size, or no noise: 0.
    assert footprint_radii(200.0, 4.0, noise, threshold, 1e3) > radius[0]
    assert footprint_radii(100.0, 4.0, noise, 0.1, 1e3) > radius[0]
    assert footprint_radii(100.0, 4.0, noise, threshold, 5.0) == 5.0
    np.testing.assert_array_equal(
        footprint_radii([np.nan, 10.0, -1.0, 1e-9], [2.0, np.nan, 2.0, 2.0], noise, 1.0, 1e3),
        0.0)
    assert footprint_radii(100.0, 4.0, 0.0, 1.0, 1e3) == 0.0


def test_footprint_groups_link_overlapping_footprints_within_the_size_limit():
    ra0, dec0 = 150.0, 2.0
    step = 2.0 * ARCSEC / np.cos(np.radians(dec0))
    ra = ra0 + step * np.arange(4)          # a row 2" apart
    dec = np.full(4, dec0)
    np.testing.assert_array_equal(footprint_groups(ra, dec, np.full(4, 0.9), 1.0, 5),
                                  friends_of_friends(ra, dec, 1.0))     # 1.8" < 2": alone
    np.testing.assert_array_equal(footprint_groups(ra, dec, np.full(4, 1.1), 1.0, 5),
                                  [0, 0, 0, 0])                         # 2.2" > 2": a chain
    # The limit: groups of at most 2, the most overlapping pairs first (1-2 is closest).
    ra_uneven = ra0 + step * np.array([0.0, 1.0, 1.9, 2.9])
    labels = footprint_groups(ra_uneven, dec, np.full(4, 1.1), 1.0, 2)
    np.testing.assert_array_equal(labels, [0, 1, 1, 2])
    # A friend-of-friend group larger than the limit is never split, nor grown.
    tight = ra0 + 0.4 * step * np.arange(3)  # 0.8" apart: one friend-of-friend group
    labels = footprint_groups(np.r_[tight, ra0 + 3 * step], np.full(4, dec0),
                              np.full(4, 3.0), 1.0, 2)
    np.testing.assert_array_equal(labels, [0, 0, 0, 1])
    # Radii of 0 or NaN add no link.
    np.testing.assert_array_equal(footprint_groups(ra, dec, [0, np.nan, 0, 0], 1.0, 5),
                                  [0, 1, 2, 3])


def test_footprint_groups_do_not_depend_on_the_catalogue_order():
    rng = np.random.default_rng(4)
    n = 400
    ra = 150 + rng.uniform(0, 60 * ARCSEC, n)
    dec = 2 + rng.uniform(0, 60 * ARCSEC, n)
    radius = rng.uniform(0.2, 2.0, n)
    labels = footprint_groups(ra, dec, radius, 1.0, 3)
    sizes = np.bincount(labels)
    assert np.count_nonzero(sizes > 1) > 20
    fof = friends_of_friends(ra, dec, 1.0)
    for g in np.flatnonzero(sizes > 3):  # only a friend-of-friend group is that large
        members = labels == g
        assert len(np.unique(fof[members])) == 1 and np.sum(fof == fof[members][0]) == sizes[g]
    order = rng.permutation(n)
    shuffled = footprint_groups(ra[order], dec[order], radius[order], 1.0, 3)
    # The same partition: objects share a label in one exactly when they do in the other.
    same = labels[order][:, None] == labels[order][None, :]
    np.testing.assert_array_equal(same, shuffled[:, None] == shuffled[None, :])


def test_build_tasks_with_footprints_and_the_config_checks():
    cat = {"id": np.arange(1, 4), "ra": 150.0 + np.array([0.0, 1.5, 30.0]) * ARCSEC,
           "dec": np.full(3, 2.0), "size": np.full(3, np.nan)}
    assert [t.members for t in build_tasks(cat, 1.0, 5)] == [(0,), (1,), (2,)]
    tasks = build_tasks(cat, 1.0, 5, footprints=np.array([1.0, 1.0, 1.0]))
    assert [t.members for t in tasks] == [(0, 1), (2,)]
    with pytest.raises(InvalidArgumentError, match="grouping"):
        PipelineConfig(grouping="overlap").validate()
    with pytest.raises(InvalidArgumentError, match="footprint_threshold"):
        PipelineConfig(footprint_threshold=0.0).validate()


def test_footprint_mask_is_a_disc_clipped_to_the_stamp():
    mask = footprint_mask(40, (100, 200), [120.0], [220.0], [6.0])
    assert mask[20, 20] and mask[20, 26] and not mask[20, 27] and not mask[27, 27]
    assert abs(mask.sum() - np.pi * 36) < 0.1 * np.pi * 36
    edge = footprint_mask(40, (100, 200), [98.0], [220.0], [6.0])  # centre off the stamp
    assert edge[20, :5].all() and not edge[20, 5:].any()
    assert not footprint_mask(40, (0, 0), [500.0, np.nan], [5.0, 5.0], [6.0, 6.0]).any()


@pytest.fixture(scope="module")
def pair_scene(field, bank):
    """16 faint galaxies (m = 22.5, r_e = 0.3") each 1.5" from a bright one (20.5, 0.4"):
    beyond the 1" linking length, but in each other's light. One exposure, detected."""
    result = field[0]
    psf_path = result.exposures[0].psf
    rng = np.random.default_rng(3)
    k, spacing, columns = 16, 90, 4
    cx = (np.arange(k) % columns + 0.5) * spacing + rng.uniform(-0.5, 0.5, k)
    cy = (np.arange(k) // columns + 0.5) * spacing + rng.uniform(-0.5, 0.5, k)
    theta = rng.uniform(0, 2 * np.pi, k)
    e = rng.normal(0, 0.25, (2, 2 * k)).clip(-0.6, 0.6)
    objects = {"x": np.r_[cx, cx + 15 * np.cos(theta)], "y": np.r_[cy, cy + 15 * np.sin(theta)],
               "mag": np.r_[np.full(k, 22.5), np.full(k, 20.5)], "e1": e[0], "e2": e[1],
               "re": np.r_[np.full(k, 0.3), np.full(k, 0.4)]}
    exposure, ra, dec = paint(objects, spacing * columns, 5, psf_path, bank)
    catalogue, exposures = detect_and_segment([exposure])
    match = match_catalogues(catalogue["RA"], catalogue["DEC"], ra, dec)
    return catalogue, exposures, [load_psf(psf_path)], match, e, k


def _target_rms(scene, bank, config):
    catalogue, exposures, psfs, match, e, k = scene
    table = measure_catalogue(exposures, psfs, catalogue, measure_config=fast(), config=config,
                              bank=bank, progress=False)
    ok = match.index >= 0
    truth = match.index[ok]
    target = truth < k
    d1 = np.asarray(table["G1"])[ok][target] - e[0][truth[target]]
    d2 = np.asarray(table["G2"])[ok][target] - e[1][truth[target]]
    return float(np.sqrt(np.mean(0.5 * (d1**2 + d2**2)))), table


def test_footprint_grouping_beats_the_old_grouping_on_bright_neighbours(pair_scene, bank):
    """With the 1" friend-of-friend grouping the bright neighbour is only masked by its
    segment, and its wings bias the faint galaxy; grouped by footprint, the pair is fitted
    jointly. On this scene the targets' rms error falls from 0.025 to 0.017 (MAP); the
    test asks for at least a 15 % fall (the old route gives exactly the old number)."""
    catalogue, _, _, match, _, k = pair_scene
    assert np.count_nonzero(match.index[match.index >= 0] < k) >= 14
    radii = catalogue_footprints({"id": catalogue["OBJECT_ID"], "flux": catalogue["FLUX"],
                                  "size": catalogue["FLUX_RADIUS"], "a": catalogue["A"]},
                                 pair_scene[1], pair_scene[1][0].zero_point, 0.1)
    assert np.all(radii > 0.5)
    old, old_table = _target_rms(pair_scene, bank, PipelineConfig())
    new, new_table = _target_rms(pair_scene, bank,
                                 PipelineConfig(grouping="footprint", footprint_threshold=0.1))
    assert np.all(np.asarray(old_table["GROUP_SIZE"]) == 1)
    assert np.count_nonzero(np.asarray(new_table["GROUP_SIZE"]) == 2) >= 24
    assert new < 0.85 * old, (new, old)
