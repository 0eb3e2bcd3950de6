"""``lensmc simulate`` (:mod:`lensmc.cli`): a run, and a rerun from the configuration it wrote."""

from astropy.table import Table

from lensmc.cli import main


def test_cli_simulate_and_rerun_from_config(tmp_path, capsys):
    arguments = ["simulate", "--output", str(tmp_path / "a"), "--layout", "random",
                 "--galaxies", "4", "--exposures", "1", "--clones", "2", "--seed", "9"]
    assert main(arguments) == 0
    assert capsys.readouterr().out.strip().endswith("truth.fits")
    truth = Table.read(tmp_path / "a" / "truth.fits")
    assert set(truth["CLONE_ID"]) == {0, 1} and int((~truth["IS_STAR"]).sum()) == 8
    assert main(["simulate", "--output", str(tmp_path / "b"),
                 "--config", str(tmp_path / "a" / "config.json")]) == 0
    image = "patch000_clone1_exp0.fits"
    assert (tmp_path / "a" / image).read_bytes() == (tmp_path / "b" / image).read_bytes()
    assert main(["simulate", "--output", str(tmp_path / "c"), "--shear", "1.5"]) == 2
    assert "shear.magnitude" in capsys.readouterr().err
