"""The plots (:mod:`lensmc.plots`): each writes a non-empty PNG from realistic inputs.
"""

import numpy as np
import pytest

from lensmc.calibration import bias_split, binned_shear_bias
from lensmc.errors import InvalidArgumentError
from calibration_helpers import make_catalogue


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    assert path.stat().st_size > 5000  # an empty canvas is ~2 kB
    assert path.read_bytes()[:8] == PNG_SIGNATURE


@pytest.fixture(scope="module")
def catalogue():
    rng = np.random.default_rng(99)
    cat = make_catalogue(rng, 600, 10, m=(-4e-3, -3e-3), c=(-2e-4, 1e-5), clones=True,
                         noise=(0.005, 0.05))
    cat["magnitude"] = np.repeat(rng.uniform(20, 24.5, len(cat["e"]) // 4), 4)
    return cat


def test_plot_mc_plane(tmp_path, catalogue):
    from matplotlib.figure import Figure

    from lensmc import plots

    split = bias_split(catalogue["e"], catalogue["e_sel"], catalogue["g"], catalogue["weight"],
                       groups=catalogue["clone_set"])
    path = tmp_path / "mc.png"
    figure = plots.plot_mc_plane({"measurement": split.measurement, "selection": split.selection},
                                 path)
    assert isinstance(figure, Figure)
    assert_png(path)


def test_plot_bias_binned(tmp_path, catalogue):
    from lensmc import plots

    table = binned_shear_bias(catalogue["e"], catalogue["g"], catalogue["weight"],
                              catalogue["magnitude"], e_sel=catalogue["e_sel"],
                              groups=catalogue["clone_set"])
    for part in ("", "_meas"):
        path = tmp_path / f"binned{part}.png"
        plots.plot_bias_binned(table, path, part=part)
        assert_png(path)
    with pytest.raises(InvalidArgumentError, match="part"):
        plots.plot_bias_binned(table, tmp_path / "x.png", part="meas")


def test_plot_residuals(tmp_path):
    from lensmc import plots

    rng = np.random.default_rng(4)
    y, x = np.mgrid[:48, :48] - 23.5
    model = np.stack([100 * np.exp(-(x**2 + (y * s) ** 2) / 20) for s in (1.0, 1.5)])
    weight = np.ones_like(model)
    weight[1, :5] = 0  # a masked strip
    data = model + rng.normal(size=model.shape)
    path = tmp_path / "residuals.png"
    plots.plot_residuals(data, model, weight, path, titles=["one", "two"])
    assert_png(path)


def test_plot_chi2_histogram(tmp_path):
    from lensmc import plots

    rng = np.random.default_rng(6)
    dof = 2000
    chi2_nu = np.r_[rng.chisquare(dof, 5000) / dof, 3.0, np.nan]
    path = tmp_path / "chi2.png"
    plots.plot_chi2_histogram(chi2_nu, path, dof=dof)
    assert_png(path)


def test_plot_ellipticity_scatter(tmp_path, catalogue):
    from lensmc import plots

    path = tmp_path / "scatter.png"
    plots.plot_ellipticity_scatter(catalogue["e_sel"], catalogue["e"], path,
                                   weight=catalogue["weight"])
    assert_png(path)
