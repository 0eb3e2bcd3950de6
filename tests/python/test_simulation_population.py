"""The source population (:mod:`lensmc.simulation.population`): its documented distributions."""

import numpy as np
import pytest

from lensmc.simulation import PopulationConfig, draw_sources


def test_population_follows_its_documented_distributions():
    config = PopulationConfig()
    sources = draw_sources(40000, 2000, config, 25.719, np.random.default_rng(4))
    galaxy = ~sources.is_star
    mag = sources.magnitude[galaxy]
    assert mag.min() >= 20.0 and mag.max() <= 24.5
    counts, edges = np.histogram(mag, bins=9, range=(20.0, 24.5))
    slope = np.polyfit(0.5 * (edges[1:] + edges[:-1]), np.log10(counts), 1)[0]
    assert slope == pytest.approx(0.3, abs=0.02)
    near_22 = np.abs(mag - 22.0) < 0.1
    assert np.median(sources.re[galaxy][near_22]) == pytest.approx(0.3, rel=0.05)
    assert sources.re[galaxy].min() >= 0.05 and sources.re[galaxy].max() <= 1.5
    e = np.hypot(sources.e1, sources.e2)[galaxy]
    assert e.max() < 0.9 and np.std(sources.e1[galaxy]) == pytest.approx(0.25, rel=0.05)
    assert np.mean(sources.bulge_fraction[galaxy]) == pytest.approx(0.25, abs=0.01)
    stars = sources.is_star
    assert np.all(sources.re[stars] == 0) and sources.magnitude[stars].max() <= 26.0
