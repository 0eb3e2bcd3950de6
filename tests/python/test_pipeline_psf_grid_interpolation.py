"""The FITS PSF grid's interpolation in position: Keys' cubic convolution on a full regular
grid, the Delaunay-linear path otherwise. The reference is the analytic PSF of
``test_pipeline_psf_models`` (a Gaussian whose shape varies smoothly across the field)."""

import numpy as np

from lensmc.pipeline.psf_models import GridPSFModel, load_psf_model, psf_moments
from test_pipeline_psf_models import OVERSAMPLING, SIZE, truth_image, write_grid

#: Positions between the nodes (none on a node), inside the grid.
POSITIONS = [(150.0, 420.0), (37.0, 555.0), (301.0, 299.0), (480.0, 75.0), (520.0, 510.0)]


def _errors(model):
    """Largest |error| in e1, e2 and relative size over POSITIONS."""
    worst = np.zeros(3)
    for x, y in POSITIONS:
        e1, e2, size = psf_moments(model.at(x, y), OVERSAMPLING)
        t1, t2, tsize = psf_moments(truth_image(x, y, effective=False), OVERSAMPLING)
        worst = np.maximum(worst, [abs(e1 - t1), abs(e2 - t2), abs(size / tsize - 1)])
    return worst


def test_cubic_on_a_regular_grid_is_far_closer_than_linear(tmp_path):
    nodes = np.linspace(0, SIZE, 7)
    xs, ys = (a.ravel() for a in np.meshgrid(nodes, nodes))
    cubic = load_psf_model(write_grid(tmp_path / "full.fits", xs, ys))
    # The same nodes but one: not a full grid, so the Delaunay-linear path.
    linear = load_psf_model(write_grid(tmp_path / "gap.fits", xs[1:], ys[1:]))
    assert isinstance(cubic, GridPSFModel) and cubic._regular() is not None
    assert linear._regular() is None
    cubic_error, linear_error = _errors(cubic), _errors(linear)
    # Measured on 100-pixel cells: cubic (4.5e-7, 2.6e-7, 1.1e-6), linear (3.3e-5, 2.6e-5,
    # 9.0e-4) in (e1, e2, relative size).
    assert np.all(cubic_error < 0.1 * linear_error), (cubic_error, linear_error)
    assert np.all(cubic_error < [3e-6, 3e-6, 1e-5]), cubic_error


def test_cubic_keeps_unit_sum_reproduces_nodes_and_stays_inside_the_grid(tmp_path):
    nodes = np.linspace(0, SIZE, 5)
    xs, ys = (a.ravel() for a in np.meshgrid(nodes, nodes))
    model = load_psf_model(write_grid(tmp_path / "grid.fits", xs, ys))
    for x, y in [(0.0, 0.0), (SIZE, SIZE), (10.0, SIZE - 3.0), (333.3, 1.0)]:
        assert abs(model.at(x, y).sum() - 1) < 1e-12
    node = model.images[int(np.flatnonzero((xs == nodes[1]) & (ys == nodes[3]))[0])]
    np.testing.assert_allclose(model.at(nodes[1], nodes[3]), node / node.sum(), atol=1e-15)
    assert model.valid(SIZE, 0.0) and not model.valid(SIZE + 0.5, 0.0)
