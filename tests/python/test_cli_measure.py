"""``lensmc measure`` (:mod:`lensmc.cli_measure`): a run from files, with detection, chains and
two workers, and unusable arguments rejected with a message naming them.
"""

import numpy as np
import pytest
from astropy.table import Table

from lensmc.cli import main
from lensmc.pipeline import read_catalogue_file
from pipeline_helpers import ERROR


def test_cli_measure(field, tmp_path, capsys):
    result = field[0]
    images = [a for f in result.exposures for a in ("--image", str(f.image))]
    output = tmp_path / "shear.fits"
    status = main(["measure", *images, "--psf", str(result.psfs[0]), "--catalog",
                   str(result.truth_path), "--output", str(output), "--fast", "--no-progress",
                   "--seed", "4"])
    assert status == 0
    assert capsys.readouterr().out.strip() == str(output)
    table = read_catalogue_file(output)
    assert len(table) == len(result.truth)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    # Detection instead of a catalogue, chains, two workers, HDF5 when h5py is there.
    detections = tmp_path / "detections.fits"
    output = tmp_path / "shear2.fits"
    status = main(["measure", *images, "--psf", str(result.psfs[0]), "--psf",
                   str(result.psfs[0]), "--output", str(output), "--detections",
                   str(detections), "--chains", "--burn-in", "150", "--samples", "20",
                   "--workers", "2", "--no-progress", "--zero-point", "26.719"])
    assert status == 0
    table, chains = read_catalogue_file(output, chains=True)
    assert len(table) == len(Table.read(detections)) == len(result.truth)
    assert len(chains) == 20 * len(table)
    zero_point_shift = table["MAGNITUDE"] - (-2.5 * np.log10(table["FLUX"]) + 25.719)
    np.testing.assert_allclose(zero_point_shift, 1.0, atol=1e-9)


@pytest.mark.parametrize("arguments, message", [
    (["--psf", "missing.fits"], "no such file"),
    (["--weight", "{image}"], "--weight: give one per --image"),
    (["--zero-point", "1", "2", "3"], "--zero-point"),
    (["--fast", "--chains"], "--chains"),
    (["--output", "/nonexistent/dir/out.fits"], "does not exist"),
    (["--r-friend", "-1"], "r_friend"),
    (["--detect-threshold", "0"], "threshold"),
    (["--burn-in", "-5"], "measurement settings"),
    (["--noise", "weight"], "needs --weight or --rms"),
    (["--oversampling", "3", "3"], "one per --psf"),
])
def test_cli_measure_rejects_unusable_arguments(field, tmp_path, capsys, arguments, message):
    result = field[0]
    image = str(result.exposures[0].image)
    base = {"--image": [image, str(result.exposures[1].image)],
            "--psf": [str(result.psfs[0])], "--output": [str(tmp_path / "out.fits")]}
    given = [a.format(image=image) for a in arguments]
    argv = ["measure"]
    for option, values in base.items():
        if option not in given:
            for value in values:
                argv += [option, value]
    status = main(argv + given + ["--no-progress"])
    assert status == 2
    assert message in capsys.readouterr().err


def test_cli_grouping_and_background_options_reach_the_pipeline(field, tmp_path,
                                                                 measure_catalogue_calls):
    result = field[0]
    common = ["measure", "--image", str(result.exposures[0].image), "--psf",
              str(result.psfs[0]), "--catalog", str(result.truth_path), "--fast",
              "--no-progress"]
    assert main([*common, "--output", str(tmp_path / "a.fits")]) == 0
    assert main([*common, "--output", str(tmp_path / "b.fits"), "--grouping", "footprint",
                 "--mask-footprints", "--no-background-refit"]) == 0
    default, chosen = (call["config"] for call in measure_catalogue_calls)
    assert (default.grouping, default.mask_footprints, default.background_refit) == \
        ("fof", False, True)
    assert (chosen.grouping, chosen.mask_footprints, chosen.background_refit) == \
        ("footprint", True, False)
    assert len(Table.read(tmp_path / "b.fits")) == len(result.truth)
