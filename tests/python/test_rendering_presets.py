"""Named template models: ``TemplateBank.preset`` ("default", "paper", "long_disc"), the engine's
``ProfileConfig.paper()``, and ``lensmc measure --model-preset``."""

import pytest

import lensmc
from lensmc import _core
from lensmc.cli import main

FIELDS = ("disc_truncation", "bulge_sersic_index", "bulge_size_ratio", "bulge_truncation",
          "kappa_max", "kappa_step")
#: The paper's model (DESIGN.md section 2).
PAPER = {"disc_truncation": 4.5, "bulge_sersic_index": 1.0, "bulge_size_ratio": 0.15,
         "bulge_truncation": 4.5}


def _settings(config):
    return {name: getattr(config, name) for name in FIELDS}


def test_paper_preset_is_the_papers_model():
    config = lensmc.TemplateBank.preset("paper").config
    assert {name: getattr(config, name) for name in PAPER} == PAPER
    assert _settings(_core.ProfileConfig.paper()) == _settings(config)
    # The tables' extent and spacing are the defaults', not part of the model.
    assert (config.kappa_max, config.kappa_step) == (_core.ProfileConfig().kappa_max,
                                                     _core.ProfileConfig().kappa_step)


def test_default_bank_follows_the_engine_defaults():
    expected = _settings(_core.ProfileConfig())
    assert _settings(lensmc.TemplateBank().config) == expected
    assert _settings(lensmc.TemplateBank.preset("default").config) == expected
    assert lensmc.MODEL_PRESETS == ("default", "paper", "long_disc")


def test_long_disc_is_the_papers_model_with_the_disc_cut_at_8():
    config = lensmc.TemplateBank.preset("long_disc").config
    assert {name: getattr(config, name) for name in PAPER} == {**PAPER, "disc_truncation": 8.0}


def test_preset_overrides_and_bad_names():
    bank = lensmc.TemplateBank.preset("paper", disc_truncation=8.0)
    assert bank.config.disc_truncation == 8.0
    assert bank.config.bulge_size_ratio == 0.15
    with pytest.raises(lensmc.InvalidArgumentError, match="name"):
        lensmc.TemplateBank.preset("published")
    with pytest.raises(lensmc.InvalidArgumentError, match="disc_radius"):
        lensmc.TemplateBank.preset("paper", disc_radius=8.0)
    with pytest.raises(lensmc.InvalidArgumentError, match="disc_truncation"):
        lensmc.TemplateBank(disc_truncation=float("nan"))


def test_cli_model_preset_reaches_the_run(field, tmp_path, measure_catalogue_calls):
    result = field[0]
    common = ["measure", "--image", str(result.exposures[0].image), "--psf",
              str(result.psfs[0]), "--catalog", str(result.truth_path), "--fast",
              "--no-progress"]
    assert main([*common, "--output", str(tmp_path / "a.fits")]) == 0
    assert main([*common, "--output", str(tmp_path / "b.fits"), "--model-preset",
                 "paper"]) == 0
    assert main([*common, "--output", str(tmp_path / "d.fits"), "--model-preset",
                 "long_disc"]) == 0
    default, paper, long_disc = (call["bank"] for call in measure_catalogue_calls)
    assert _settings(default.config) == _settings(_core.ProfileConfig())
    assert _settings(paper.config) == _settings(_core.ProfileConfig.paper())
    assert long_disc.config.disc_truncation == 8.0
    with pytest.raises(SystemExit) as exit_:
        main([*common, "--output", str(tmp_path / "c.fits"), "--model-preset", "published"])
    assert exit_.value.code == 2
