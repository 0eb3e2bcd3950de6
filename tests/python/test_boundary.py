"""Conversions and errors at the Python boundary.

DESIGN.md section 4: arrays are converted once, at the boundary, to native-endian,
C-contiguous float64 (astropy hands out big-endian arrays, slicing gives strided views,
users pass float32 or integer images), and anything that cannot be converted faithfully is
rejected with an InvalidArgumentError, also a ValueError, whose message names the argument.
Silent garbage from a misread buffer is the failure these tests exist to prevent.
"""

import sys

import numpy as np
import pytest

import lensmc

STAMP = 32
PARAMS = dict(e1=0.25, e2=-0.1, re=0.2, du=0.012, dv=-0.027)


def gaussian_psf(size=63, sigma=2.1, centre=None):
    """A round Gaussian sampled on a size x size oversampled grid around `centre`
    (default: the central pixel of an odd size), normalised to unit sum."""
    c = (size - 1) / 2 if centre is None else centre
    y, x = np.indices((size, size)) - c
    psf = np.exp(-0.5 * (x**2 + y**2) / sigma**2)
    return psf / psf.sum()


@pytest.fixture(scope="module")
def psf():
    return gaussian_psf()


def render(bank, psf, jacobian=((0.1, 0.0), (0.0, 0.1)), **convolver_options):
    convolver = lensmc.PSFConvolver(psf, stamp_size=STAMP, **convolver_options)
    return lensmc.GalaxyRenderer(bank, convolver, jacobian=jacobian).render(**PARAMS)


@pytest.fixture(scope="module")
def reference(bank, psf):
    """The render from the canonical input: a C-contiguous, native float64 PSF."""
    return render(bank, psf)


def assert_same_render(ours, reference):
    for image, expected in zip(ours, reference):
        np.testing.assert_array_equal(image, expected)


# --- accepted inputs -------------------------------------------------------------------

SWAPPED = ">f8" if sys.byteorder == "little" else "<f8"


def interleaved(a):
    """A view of `a` with a column stride of two elements (as from slicing)."""
    storage = np.zeros((a.shape[0], 2 * a.shape[1]))
    storage[:, ::2] = a
    return storage[:, ::2]


@pytest.mark.parametrize("convert, layout", [
    pytest.param(lambda a: a.astype(SWAPPED), lambda a: not a.dtype.isnative,
                 id="non-native-endian"),
    pytest.param(np.asfortranarray, lambda a: not a.flags.c_contiguous, id="fortran-order"),
    pytest.param(interleaved, lambda a: not a.flags.c_contiguous, id="strided-view"),
    pytest.param(lambda a: a[::-1, ::-1].copy()[::-1, ::-1], lambda a: a.strides[0] < 0,
                 id="negative-strides"),
    pytest.param(lambda a: a.tolist(), lambda a: isinstance(a, list), id="nested-list"),
])
def test_equivalent_layouts_give_identical_renders(convert, layout, bank, psf, reference):
    """The same float64 values in any memory layout or byte order render bit for bit alike."""
    converted = convert(psf)
    assert layout(converted)  # the input really is in the unusual layout
    assert_same_render(render(bank, converted), reference)


def test_float32_psf_is_widened_exactly(bank, psf):
    """A float32 PSF renders as its exact float64 widening."""
    single = psf.astype(np.float32)
    assert_same_render(render(bank, single), render(bank, single.astype(np.float64)))


@pytest.mark.parametrize("dtype", [np.int16, np.int64, np.uint16, ">i4"])
def test_integer_psf_is_accepted(dtype, bank, psf):
    """An integer PSF (say a star in ADU) is converted to float64 and renormalised, with the
    same warning and the same render as the equivalent float64 image."""
    counts = np.round(psf * 20000.0)
    with pytest.warns(lensmc.PSFNormalisationWarning, match="psf"):
        expected = render(bank, counts)
    with pytest.warns(lensmc.PSFNormalisationWarning, match="psf"):
        assert_same_render(render(bank, counts.astype(dtype)), expected)


def test_bulge_psf_and_jacobian_conversions(bank, psf):
    """The bulge PSF and the Jacobian go through the same conversions."""
    jacobian = np.array([[-0.1, 0.01], [0.02, 0.1]])
    expected = render(bank, psf, jacobian=jacobian, bulge_psf=gaussian_psf(sigma=2.4))
    ours = render(bank, psf, jacobian=np.asfortranarray(jacobian.astype(SWAPPED)),
                  bulge_psf=np.asfortranarray(gaussian_psf(sigma=2.4).astype(SWAPPED)))
    assert_same_render(ours, expected)
    ours = render(bank, psf, jacobian=jacobian.tolist(), bulge_psf=gaussian_psf(sigma=2.4))
    assert_same_render(ours, expected)


def test_outputs_are_native_c_contiguous_float64(bank, psf):
    """Renders and template values come back as ordinary, writeable, native float64 arrays."""
    disc, bulge = render(bank, psf)
    kappa = np.linspace(0.0, 10.0, 12).reshape(3, 4).astype(SWAPPED)
    values = bank.value("disc", kappa)
    for array, shape in ((disc, (STAMP, STAMP)), (bulge, (STAMP, STAMP)), (values, (3, 4))):
        assert array.shape == shape
        assert array.dtype == np.float64 and array.dtype.isnative
        assert array.flags.c_contiguous and array.flags.writeable
    np.testing.assert_array_equal(values, bank.value("disc", kappa.astype(np.float64)))


def test_even_psf_with_explicit_centre(bank, psf, reference):
    """Even-sized PSFs need an explicit centre and then mean what they say.

    The N/2 convention: the odd PSF padded with a leading row and column holds the same
    samples at the same offsets from pixel (32, 32), so the render is identical. The
    geometric convention: a Gaussian sampled around (31.5, 31.5) is the same band-limited
    PSF (its aliasing is below 1e-9), so the render agrees to rounding (1.2e-15 measured;
    a centre wrong by one oversampled pixel changes it by 0.06).
    """
    padded = np.pad(psf, ((1, 0), (1, 0)))
    assert_same_render(render(bank, padded, centre=(32, 32)), reference)
    geometric = gaussian_psf(size=64, centre=31.5)
    for image, expected in zip(render(bank, geometric, centre=(31.5, 31.5)), reference):
        np.testing.assert_allclose(image, expected, rtol=0, atol=1e-14)


def test_unnormalised_psf_warns_and_is_renormalised(bank, psf, reference):
    """A PSF summing to 2.5 warns, naming the argument, and renders as if normalised; a sum
    within the 1e-3 tolerance is silently accepted (warnings are errors in this suite)."""
    with pytest.warns(lensmc.PSFNormalisationWarning, match=r"^psf: sums to 2\.5"):
        scaled = render(bank, 2.5 * psf)
    for image, expected in zip(scaled, reference):
        np.testing.assert_allclose(image, expected, rtol=0, atol=1e-15)
    with pytest.warns(lensmc.PSFNormalisationWarning, match=r"^bulge_psf: sums to 0\.5"):
        render(bank, psf, bulge_psf=0.5 * psf)
    render(bank, 1.0005 * psf)


# --- rejected inputs -------------------------------------------------------------------

BAD_ARRAYS = {
    "complex": lambda a: a.astype(np.complex128),
    "bool": lambda a: a > 0,
    "object": lambda a: a.astype(object),
    "string": lambda a: a.astype(str),
    "bytes": lambda a: a.astype(bytes),
    "datetime": lambda a: np.zeros(a.shape, dtype="datetime64[s]"),
    "3-D": lambda a: a[np.newaxis],
    "1-D": lambda a: a[0],
    "0-D": lambda a: np.float64(1.0),
    "empty": lambda a: np.zeros((0, 0)),
    "empty-rows": lambda a: np.zeros((0, 5)),
}


def assert_invalid_argument(excinfo, name):
    """The error is the library's InvalidArgumentError, a ValueError, naming `name`."""
    assert isinstance(excinfo.value, lensmc.InvalidArgumentError)
    assert isinstance(excinfo.value, lensmc.LensMCError)
    assert isinstance(excinfo.value, ValueError)
    assert str(excinfo.value).startswith(f"{name}:")


@pytest.mark.parametrize("kind", list(BAD_ARRAYS))
@pytest.mark.parametrize("argument", ["psf", "bulge_psf"])
def test_bad_psf_arrays_are_rejected(kind, argument, psf):
    bad = BAD_ARRAYS[kind](psf)
    kwargs = {"psf": bad} if argument == "psf" else {"psf": psf, "bulge_psf": bad}
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        lensmc.PSFConvolver(stamp_size=STAMP, **kwargs)
    assert_invalid_argument(excinfo, argument)


@pytest.mark.parametrize("kind", list(BAD_ARRAYS))
def test_bad_jacobian_arrays_are_rejected(kind, bank, psf):
    convolver = lensmc.PSFConvolver(psf, stamp_size=STAMP)
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        lensmc.GalaxyRenderer(bank, convolver, jacobian=BAD_ARRAYS[kind](np.eye(2) * 0.1))
    assert_invalid_argument(excinfo, "jacobian")


@pytest.mark.parametrize("argument, call", [
    ("psf", lambda p, c, b: lensmc.PSFConvolver([[1.0, 0.0], [0.0]], stamp_size=STAMP)),
    ("centre", lambda p, c, b: lensmc.PSFConvolver(p[:-1, :-1], stamp_size=STAMP,
                                                   centre=("middle", "middle"))),
    ("jacobian", lambda p, c, b: lensmc.GalaxyRenderer(b, c, jacobian=[[0.1, 0.0], [0.1]])),
    ("offset", lambda p, c, b: lensmc.GalaxyRenderer(b, c, offset=("east", 0.0))),
], ids=["ragged-psf", "string-centre", "ragged-jacobian", "string-offset"])
def test_unconvertible_sequences_name_the_argument(argument, call, bank, psf):
    convolver = lensmc.PSFConvolver(psf, stamp_size=STAMP)
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        call(psf, convolver, bank)
    assert_invalid_argument(excinfo, argument)


def off_centre(psf):
    """The PSF moved by 2 oversampled pixels (0.67 native pixels) along x and y."""
    return np.roll(psf, (2, 2), axis=(0, 1))


BAD_PSFS = {
    # name: (how to damage the PSF, extra PSFConvolver arguments, text in the message)
    "nan": (lambda a: np.where(a == a.max(), np.nan, a), {}, "NaN"),
    "inf": (lambda a: np.where(a == a.min(), np.inf, a), {}, "infinite"),
    "zero-sum": (np.zeros_like, {}, "positive sum"),
    "negative": (lambda a: -a, {}, "positive sum"),
    "even-size": (lambda a: a[:-1, :-1], {}, "even size 62"),
    "even-rows": (lambda a: a[:-1, :], {}, "even size 62 along y"),
    "off-centre": (off_centre, {}, "centroid"),
    "off-centre-tight": (lambda a: np.roll(a, 1, axis=1), {"max_centroid_offset": 0.2},
                         "centroid"),
    "centre-outside": (lambda a: a, {"centre": (70.0, 31.0)}, "outside"),
    "centre-negative": (lambda a: a, {"centre": (-1.0, 31.0)}, "non-negative"),
}


@pytest.mark.parametrize("case", list(BAD_PSFS))
def test_bad_psf_values_are_rejected(case, psf):
    damage, options, text = BAD_PSFS[case]
    with pytest.raises(lensmc.InvalidArgumentError, match=text) as excinfo:
        lensmc.PSFConvolver(damage(psf), stamp_size=STAMP, **options)
    assert_invalid_argument(excinfo, "psf")


def test_centroid_limit_is_configurable(psf):
    """The off-centre PSF above passes once the allowed offset covers its 0.67 pixels."""
    lensmc.PSFConvolver(off_centre(psf), stamp_size=STAMP, max_centroid_offset=1.0)


@pytest.mark.parametrize("centre", [(np.nan, 31.0), (31.0, np.inf), (31.0,), (1, 2, 3)])
def test_malformed_centre_is_rejected(centre, psf):
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        lensmc.PSFConvolver(psf[:-1, :-1], stamp_size=STAMP, centre=centre)
    assert_invalid_argument(excinfo, "centre")


@pytest.mark.parametrize("params", [
    dict(e1=1.0), dict(e2=-1.0), dict(e1=0.8, e2=0.7), dict(e1=1.5),
    dict(re=-0.1), dict(re=-np.inf),
    dict(e1=np.nan), dict(e2=np.nan), dict(re=np.nan), dict(du=np.nan), dict(dv=np.nan),
    dict(du=np.inf), dict(dv=-np.inf), dict(re=np.inf),
], ids=lambda p: ",".join(f"{k}={v}" for k, v in p.items()))
def test_bad_galaxy_parameters_are_rejected(params, bank, psf):
    renderer = lensmc.GalaxyRenderer(bank, lensmc.PSFConvolver(psf, stamp_size=STAMP))
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        renderer.render(**{**PARAMS, **params})
    assert_invalid_argument(excinfo, "params")


@pytest.mark.parametrize("jacobian", [
    [[0.0, 0.0], [0.0, 0.0]],
    [[0.1, 0.2], [0.05, 0.1]],                 # rank one
    [[0.1, 0.1], [0.1, 0.1 + 1e-9]],           # |det| far below 1e-6 max|J|^2
    [[np.nan, 0.0], [0.0, 0.1]],
    [[0.1, 0.0], [0.0, np.inf]],
    [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]],
], ids=["zero", "rank-one", "nearly-singular", "nan", "inf", "2x3"])
def test_bad_jacobians_are_rejected(jacobian, bank, psf):
    convolver = lensmc.PSFConvolver(psf, stamp_size=STAMP)
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        lensmc.GalaxyRenderer(bank, convolver, jacobian=jacobian)
    assert_invalid_argument(excinfo, "jacobian")


@pytest.mark.parametrize("call, argument", [
    (lambda p, b: lensmc.PSFConvolver(p, stamp_size=3), "stamp_size"),
    (lambda p, b: lensmc.PSFConvolver(p, stamp_size=32.5), "stamp_size"),
    (lambda p, b: lensmc.PSFConvolver(p, stamp_size=STAMP, oversampling=2.5), "oversampling"),
    (lambda p, b: lensmc.PSFConvolver(p, stamp_size=STAMP, support_threshold=0.5),
     "support_threshold"),
    (lambda p, b: lensmc.PSFConvolver(p, stamp_size=STAMP, max_centroid_offset=0.0),
     "max_centroid_offset"),
    (lambda p, b: lensmc.GalaxyRenderer(b, lensmc.PSFConvolver(p, stamp_size=STAMP))
     .render(components="all"), "components"),
    (lambda p, b: lensmc.GalaxyRenderer(b, lensmc.PSFConvolver(p, stamp_size=STAMP),
                                        offset=(np.nan, 0.0)), "offset"),
    (lambda p, b: lensmc.GalaxyRenderer(None, lensmc.PSFConvolver(p, stamp_size=STAMP)),
     "bank"),
    (lambda p, b: lensmc.GalaxyRenderer(b, p), "convolver"),
    (lambda p, b: b.value("disc", [1.0, -1.0]), "kappa"),
    (lambda p, b: b.value("disk", 1.0), "component"),
    (lambda p, b: lensmc.TemplateBank(bulge_sersic_index=-1.0), "bulge_sersic_index"),
    (lambda p, b: lensmc.TemplateBank(kappa_step=0.0), "kappa_step"),
], ids=["stamp-size", "fractional-stamp", "oversampling", "support-threshold",
        "centroid-limit", "components", "offset", "bank", "convolver", "kappa", "component",
        "sersic-index", "kappa-step"])
def test_bad_settings_name_the_argument(call, argument, bank, psf):
    with pytest.raises(lensmc.InvalidArgumentError) as excinfo:
        call(psf, bank)
    assert_invalid_argument(excinfo, argument)
