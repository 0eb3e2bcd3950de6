"""The typed Python boundary: random types, shapes and values thrown at Exposure,
PSFConvolver, MeasureConfig fields and measure_group give either a valid result or an
InvalidArgumentError naming the argument, never a TypeError, AttributeError, OverflowError
or a silent truncation. The regressions found by hand come first, then the property tests
(a bounded number of examples each, so the module stays within seconds).
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import lensmc
from lensmc import InvalidArgumentError

STAMP = 32
SQUARE = [[0.1, 0.0], [0.0, 0.1]]


def gaussian(size=33, sigma=2.0):
    y, x = np.indices((size, size)) - (size - 1) / 2
    image = np.exp(-0.5 * (x**2 + y**2) / sigma**2)
    return image / image.sum()


@pytest.fixture(scope="module")
def bank():
    return lensmc.TemplateBank()


@pytest.fixture(scope="module")
def convolver():
    return lensmc.PSFConvolver(gaussian(), STAMP)


@pytest.fixture(scope="module")
def exposure(convolver):
    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 0.01, (STAMP, STAMP))
    data[14:18, 14:18] += 1.0
    return lensmc.Exposure(data, np.full((STAMP, STAMP), 1e4), convolver, SQUARE,
                           [(STAMP / 2, STAMP / 2)])


def fast():
    config = lensmc.MeasureConfig()
    config.map_only = True
    return config


@pytest.mark.parametrize("ids", [[2**64], [-1], ["a"], [1.7], [math.nan], [True], "1", 3,
                                 [[1]], [None]])
def test_measure_group_ids_that_are_not_uint64_are_refused(bank, exposure, ids):
    with pytest.raises(InvalidArgumentError, match="ids"):
        lensmc.measure_group([exposure], ids, bank, fast())


def test_measure_group_integral_float_id_is_the_integer(bank, exposure):
    a = lensmc.measure_group([exposure], [7.0], bank, fast())[0]
    b = lensmc.measure_group([exposure], [np.uint64(7)], bank, fast())[0]
    assert a["id"] == b["id"] == 7 and a["e1"] == b["e1"]
    big = lensmc.measure_group([exposure], [2**64 - 1], bank, fast())[0]
    assert big["id"] == 2**64 - 1


@pytest.mark.parametrize("config", [{}, "fast", 1, lensmc.MeasureConfig().sampler])
def test_measure_group_config_of_another_type_is_refused(bank, exposure, config):
    with pytest.raises(InvalidArgumentError, match="config"):
        lensmc.measure_group([exposure], [1], bank, config)


@pytest.mark.parametrize("name, value", [
    ("oversampling", math.nan), ("stamp_size", math.nan), ("stamp_size", "64"),
    ("stamp_size", 64.5), ("oversampling", True), ("stamp_size", 2**70),
    ("stamp_size", None), ("support_threshold", "x"), ("max_centroid_offset", math.inf),
])
def test_psf_convolver_setting_of_wrong_type_or_value_is_refused(name, value):
    options = {"stamp_size": 64, name: value}
    with pytest.raises(InvalidArgumentError, match=name) as error:
        lensmc.PSFConvolver(gaussian(), **options)
    if name == "stamp_size" and value == "64":
        assert "'64' (str)" in str(error.value)  # says it was a string, not "got 64"


def test_psf_convolver_integral_floats_are_accepted():
    assert lensmc.PSFConvolver(gaussian(), 32.0, oversampling=3.0).stamp_size == 32


def test_measure_config_seed_out_of_range_is_refused():
    config = lensmc.MeasureConfig()
    for value in (-1, 2**64, 1.5, "1", None):
        with pytest.raises(InvalidArgumentError, match="seed"):
            config.seed = value


# --- Property tests ------------------------------------------------------------------

ALLOWED = (InvalidArgumentError,)

scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(-3, 70), st.sampled_from([0, -1, 2**31, 2**63, 2**64, -2**63 - 1, 10**30]),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.text(max_size=4), st.binary(max_size=4), st.just(object()),
    st.complex_numbers(max_magnitude=10))

arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int16, np.uint8, np.bool_,
                           np.complex128, np.dtype(">f8"), np.object_]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=40),
    elements=None)

anything = st.one_of(scalars, arrays, st.lists(scalars, max_size=4),
                     st.lists(st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2),
                              max_size=3),
                     st.dictionaries(st.text(max_size=2), scalars, max_size=2))

PROPERTY = settings(max_examples=120, deadline=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))


def call(function, *args, **kwargs):
    """The function's result, or None for an InvalidArgumentError; anything else fails."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return function(*args, **kwargs)
        except ALLOWED:
            return None


@PROPERTY
@given(psf=st.one_of(anything, st.just(gaussian())),
       stamp_size=st.one_of(scalars, st.sampled_from([16, 32, 48])),
       oversampling=st.one_of(scalars, st.sampled_from([1, 3, 5])),
       centre=st.one_of(st.none(), anything))
def test_psf_convolver_gives_a_convolver_or_invalid_argument(psf, stamp_size, oversampling,
                                                             centre):
    if isinstance(stamp_size, int) and not isinstance(stamp_size, bool) and stamp_size > 256:
        stamp_size = 2**40  # a huge stamp must be refused, not allocated
    result = call(lensmc.PSFConvolver, psf, stamp_size, oversampling=oversampling,
                  centre=centre)
    if result is not None:
        assert result.stamp_size == int(stamp_size)
        assert result.oversampling == int(oversampling)


@PROPERTY
@given(data=st.one_of(anything, hnp.arrays(np.float64, (STAMP, STAMP))),
       weight=st.one_of(anything, st.just(np.ones((STAMP, STAMP)))),
       jacobian=st.one_of(anything, st.just(SQUARE)),
       positions=st.one_of(anything, st.just([(16.0, 16.0)])),
       offset=st.one_of(anything, st.just((0.0, 0.0))),
       use_convolver=st.booleans())
def test_exposure_gives_an_exposure_or_invalid_argument(convolver, data, weight, jacobian,
                                                        positions, offset, use_convolver):
    result = call(lensmc.Exposure, data, weight, convolver if use_convolver else data,
                  jacobian, positions, offset)
    assert result is None or isinstance(result, lensmc.Exposure)


def config_paths(config, prefix=()):
    for name, _, _ in type(config).FIELDS:
        value = getattr(config, name)
        if hasattr(type(value), "FIELDS"):
            yield from config_paths(value, prefix + (name,))
        else:
            yield prefix + (name,)


FIELD_PATHS = sorted(config_paths(lensmc.MeasureConfig()))


@PROPERTY
@given(path=st.sampled_from(FIELD_PATHS), value=st.one_of(anything, st.integers()))
def test_measure_config_field_takes_a_value_or_invalid_argument(path, value):
    config = lensmc.MeasureConfig()
    owner = config
    for name in path[:-1]:
        owner = getattr(owner, name)
    if call(setattr, owner, path[-1], value) is None:
        return
    stored = getattr(owner, path[-1])
    if isinstance(value, float) and isinstance(stored, int) and not isinstance(stored, bool):
        assert stored == value  # an integral float, never a truncated one
    call(config.validate)


# Stand-ins, replaced inside the test by the module's valid exposure and a MAP-only config.
VALID_ONE, VALID_TWO, FAST = object(), object(), object()


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
@given(exposures=st.one_of(anything, st.sampled_from([VALID_ONE, VALID_TWO])),
       ids=st.one_of(anything, st.lists(st.integers(0, 2**64 - 1), min_size=1, max_size=1)),
       config=st.one_of(st.none(), anything, st.just(FAST)),
       use_bank=st.booleans())
def test_measure_group_gives_rows_or_invalid_argument(bank, exposure, exposures, ids, config,
                                                      use_bank):
    if exposures is VALID_ONE:
        exposures = [exposure]
    elif exposures is VALID_TWO:
        exposures = [exposure, exposure]
    if config is None or config is FAST:
        config = fast()
    result = call(lensmc.measure_group, exposures, ids, bank if use_bank else ids, config)
    if result is not None:
        assert len(result) == len(ids)
        assert [r["id"] for r in result] == [int(i) for i in ids]
