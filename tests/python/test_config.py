"""lensmc.config: the config schema exported by the extension, dict round trips through it,
and type checks of values set from Python."""

import json
import pickle

import numpy as np
import pytest

from lensmc import InvalidArgumentError, MeasureConfig
from lensmc.config import config_fields, config_from_dict, config_to_dict
from lensmc.pipeline.run import measure_config_from_dict, measure_config_to_dict

PARTS = ("prior", "optimiser", "sampler")


def _classes():
    c = MeasureConfig()
    return [MeasureConfig] + [type(getattr(c, p)) for p in PARTS]


def _changed(kind, default):
    """A value of the field's kind that differs from its default (and is exactly
    representable, so that it survives the round trip bit for bit)."""
    if kind == "bool":
        return not default
    if kind == "int":
        return default + 3
    if kind == "float":
        return default * 1.5 + 0.25
    if kind == "vector":
        return [0.5, 0.25, 0.125]
    if kind == "matrix":
        return [[2.0, 0.5], [0.5, 1.0]]
    if kind == "SamplerKind":
        return "parallel_tempering" if default != "parallel_tempering" else "affine_ensemble"
    if kind == "GradientAlgorithm":
        return "lbfgs" if default != "lbfgs" else "slsqp"
    raise AssertionError(f"unexpected kind {kind}")


def _non_default_dict(config_class=MeasureConfig):
    defaults = config_to_dict(config_class())
    out = {}
    for name, kind, _ in config_class.FIELDS:
        if name in PARTS and config_class is MeasureConfig:
            out[name] = _non_default_dict(type(getattr(MeasureConfig(), name)))
        else:
            out[name] = _changed(kind, defaults[name])
    if "seed" in out:
        out["seed"] = 2**64 - 5  # beyond the int64 range
    return out


def test_every_config_class_exports_its_schema_with_docstrings():
    for cls in _classes():
        names = [f[0] for f in cls.FIELDS]
        assert len(names) == len(set(names)) > 0
        for name, kind, doc in cls.FIELDS:
            assert isinstance(getattr(cls(), name), object)
            assert len(doc) > 10, (cls.__name__, name)
            assert getattr(cls, name).__doc__ == doc
        assert config_fields(cls) == {name: doc for name, _, doc in cls.FIELDS}


def test_fields_that_were_missing_from_the_binding_are_bound():
    sampler = MeasureConfig().sampler
    names = config_fields(type(sampler))
    for name in ("initial_scales", "initial_covariance", "initial_covariance_weight",
                 "min_scale_fraction", "keep_chain"):
        assert name in names
    assert sampler.initial_scales.shape == (0,)
    assert sampler.initial_covariance.shape == (0, 0)
    assert sampler.initial_covariance_weight == 0.5
    assert sampler.min_scale_fraction == 1e-6
    assert sampler.keep_chain is False


def test_dict_has_exactly_the_schema_fields():
    d = config_to_dict(MeasureConfig())
    assert list(d) == [f[0] for f in MeasureConfig.FIELDS]
    for part in PARTS:
        part_class = type(getattr(MeasureConfig(), part))
        assert list(d[part]) == [f[0] for f in part_class.FIELDS]
    json.dumps(d)  # plain values only: it goes into headers and fingerprints


def test_round_trip_of_non_default_values_of_every_field():
    values = _non_default_dict()
    defaults = config_to_dict(MeasureConfig())
    # Every field, nested ones included, really differs from its default.
    for name, value in values.items():
        if name in PARTS:
            for key, item in value.items():
                assert item != defaults[name][key], (name, key)
        else:
            assert value != defaults[name], name
    config = config_from_dict(values)
    assert config_to_dict(config) == values
    assert config.sampler.kind.name == values["sampler"]["kind"]
    np.testing.assert_array_equal(config.sampler.initial_covariance,
                                  values["sampler"]["initial_covariance"])
    # A copy is independent of its original.
    copy = config_from_dict(config_to_dict(config))
    copy.sampler.burn_in += 1
    assert config.sampler.burn_in == values["sampler"]["burn_in"]
    # Through JSON, as in catalogue headers and checkpoints.
    assert config_to_dict(config_from_dict(json.loads(json.dumps(values)))) == values
    # The pipeline's names are the same functions.
    assert measure_config_to_dict(config) == values
    assert config_to_dict(measure_config_from_dict(values)) == values


def test_pickle_round_trip_of_every_field():
    config = config_from_dict(_non_default_dict())
    again = pickle.loads(pickle.dumps(config))
    assert config_to_dict(again) == config_to_dict(config)


def test_partial_dict_keeps_the_other_defaults():
    config = config_from_dict({"sampler": {"burn_in": 123}, "seed": 9})
    expected = config_to_dict(MeasureConfig())
    expected["sampler"]["burn_in"] = 123
    expected["seed"] = 9
    assert config_to_dict(config) == expected


def test_unknown_names_raise_naming_them():
    with pytest.raises(InvalidArgumentError, match="sampler.burnin"):
        config_from_dict({"sampler": {"burnin": 3}})
    with pytest.raises(InvalidArgumentError, match="bogus"):
        config_from_dict({"bogus": 1})
    with pytest.raises(InvalidArgumentError, match="sampler"):
        config_from_dict({"sampler": 5})


@pytest.mark.parametrize("path, value", [
    ("seed", -1),
    ("seed", 2**64),
    ("seed", 1.5),
    ("map_only", 1),
    ("map_only", "yes"),
    ("initial_re", "x"),
    ("initial_re", None),
    ("sampler.burn_in", "x"),
    ("sampler.burn_in", 2.5),
    ("sampler.burn_in", 2**40),
    ("sampler.kind", "no_such_sampler"),
    ("sampler.kind", 1),
    ("sampler.initial_scales", [[1.0, 2.0]]),
    ("sampler.initial_scales", ["a"]),
    ("sampler.initial_covariance", [1.0, 2.0]),
    ("optimiser.tolerance", True),
    ("prior", 3),
])
def test_invalid_values_set_from_python_raise_naming_the_field(path, value):
    config = MeasureConfig()
    *parents, name = path.split(".")
    target = config
    for p in parents:
        target = getattr(target, p)
    before = config_to_dict(config)
    with pytest.raises(InvalidArgumentError, match=name):
        setattr(target, name, value)
    assert config_to_dict(config) == before  # nothing changed
    with pytest.raises(InvalidArgumentError, match=name):
        config_from_dict({parents[0]: {name: value}} if parents else {name: value})


def test_accepted_values_convert():
    config = MeasureConfig()
    config.initial_re = 1  # an int for a float field
    config.seed = np.uint64(2**63)
    config.sampler.burn_in = np.int32(300)
    config.map_only = np.bool_(True)
    config.sampler.initial_scales = np.arange(3)
    config.sampler.initial_covariance = []  # empty: no initial covariance
    assert isinstance(config.initial_re, float) and config.initial_re == 1.0
    assert config.seed == 2**63 and config.sampler.burn_in == 300 and config.map_only is True
    np.testing.assert_array_equal(config.sampler.initial_scales, [0.0, 1.0, 2.0])
    assert config.sampler.initial_covariance.shape == (0, 0)


def test_arrays_are_read_only_copies():
    config = MeasureConfig()
    config.sampler.initial_scales = [1.0, 2.0]
    scales = config.sampler.initial_scales
    with pytest.raises(ValueError):
        scales[0] = 5.0  # an in-place edit would be lost: refused
    assert config.sampler.initial_scales[0] == 1.0


def test_nested_configs_are_live_parts_of_their_parent():
    config = MeasureConfig()
    config.sampler.burn_in = 321
    config.prior.e_max = 0.9
    assert config.sampler.burn_in == 321 and config.prior.e_max == 0.9
    with pytest.raises(InvalidArgumentError, match="burn_in"):
        config.sampler.burn_in = "many"
