"""Object placement (:mod:`lensmc.simulation.layout`): partners placed next to galaxies in
random fields, and fields without partners unchanged.
"""

import numpy as np
import pytest

from lensmc.errors import InvalidArgumentError
from lensmc.simulation import GalaxyModelConfig, LayoutConfig
from lensmc.simulation.layout import place_objects


def _random_layout(n_galaxies=400, **changes):
    layout = LayoutConfig(kind="random", n_galaxies=n_galaxies, **changes)
    layout.validate()
    return layout


def test_without_partners_the_positions_are_the_uniform_draws():
    layout = _random_layout(n_galaxies=50)
    re = np.full(60, 0.3)
    shape, x, y = place_objects(layout, re, GalaxyModelConfig(), 95, 3, 0.1,
                                np.random.default_rng(8))
    side = shape[0]
    border = layout.border / 0.1
    expected = np.random.default_rng(8).uniform(border, side - 1 - border, size=(2, 60))
    np.testing.assert_array_equal(np.vstack([x, y]), expected)


def test_partners_are_placed_at_the_requested_separations():
    n_galaxies, n_stars = 400, 80
    layout = _random_layout(n_galaxies, pair_fraction=0.25, pair_separation=(0.5, 2.5))
    re = np.r_[np.full(n_galaxies, 0.3), np.zeros(n_stars)]
    shape, x, y = place_objects(layout, re, GalaxyModelConfig(), 95, 3, 0.1,
                                np.random.default_rng(2))
    _, x0, y0 = place_objects(_random_layout(n_galaxies), re, GalaxyModelConfig(), 95, 3, 0.1,
                              np.random.default_rng(2))
    moved = np.flatnonzero((x != x0) | (y != y0))
    assert len(moved) == 100 and np.all(moved < n_galaxies)   # galaxies only, a quarter
    border = layout.border / 0.1
    assert np.all((x >= border) & (x <= shape[1] - 1 - border))
    assert np.all((y >= border) & (y <= shape[0] - 1 - border))
    # Each moved galaxy is 0.5-2.5" from a galaxy that did not move, each partner used once.
    still = np.setdiff1d(np.arange(n_galaxies), moved)
    d = np.hypot(x[moved, None] - x[None, still], y[moved, None] - y[None, still]) * 0.1
    matches = (d >= 0.5 - 1e-9) & (d <= 2.5 + 1e-9)
    assert np.all(matches.any(axis=1))
    partner = still[np.argmax(matches, axis=1)]
    assert len(np.unique(partner)) >= 95     # (a chance second candidate may share one)
    separations = d[matches.argmax(axis=1) * 0 + np.arange(len(moved)), matches.argmax(axis=1)]
    assert 1.2 < np.mean(separations) < 1.8  # uniform in 0.5-2.5": mean 1.5


def test_partner_settings_are_checked():
    with pytest.raises(InvalidArgumentError, match="pair_fraction"):
        LayoutConfig(kind="random", pair_fraction=0.6).validate()
    with pytest.raises(InvalidArgumentError, match="pair_fraction"):
        LayoutConfig(kind="grid", pair_fraction=0.1).validate()
    with pytest.raises(InvalidArgumentError, match="pair_separation"):
        LayoutConfig(kind="random", pair_fraction=0.1, pair_separation=(2.0, 1.0)).validate()
