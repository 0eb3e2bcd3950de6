"""Exposures, PSFs, catalogues and WCS adapters (:mod:`lensmc.pipeline.inputs`): positions from
pixels, files and tables; GalSim WCS; PSF validation; unusual array layouts; exposures that
disagree; inconsistent inputs named in the error; empty and duplicate catalogues.
"""

import numpy as np
import pytest
from astropy.io import fits
from astropy.table import Table
from astropy.wcs import WCS

from lensmc.errors import InvalidArgumentError, PSFNormalisationWarning
from lensmc.pipeline import (
    COLUMNS,
    PIPELINE_FLAGS,
    ExposureInput,
    PSFInput,
    galsim_wcs,
    load_exposure,
    load_psf,
    local_jacobian,
    read_catalogue,
    read_catalogue_file,
    write_catalogue,
)
from pipeline_helpers import (
    ERROR,
    assert_no_unflagged_nan,
    assert_tables_identical,
    measure,
    psf_variant,
    short_chains,
    sip_header,
    with_image,
)


def test_catalogue_from_pixels_fits_file_and_table(field, bank, tmp_path):
    """X/Y (0-based, first exposure), X_IMAGE/Y_IMAGE (1-based) and RA/DEC give the same
    positions; a catalogue can be a FITS file; negative (Euclid-style) ids are fine."""
    result, exposures, _, catalogue = field
    truth = result.truth
    from_pixels = read_catalogue(truth["OBJECT_ID", "X", "Y"], wcs=exposures[0].wcs)
    np.testing.assert_allclose(from_pixels["ra"], truth["RA"], atol=1e-9)
    np.testing.assert_allclose(from_pixels["dec"], truth["DEC"], atol=1e-9)
    sextractor = Table({"NUMBER": truth["OBJECT_ID"], "X_IMAGE": truth["X"][:, 0] + 1,
                        "Y_IMAGE": truth["Y"][:, 0] + 1})
    np.testing.assert_allclose(read_catalogue(sextractor, wcs=exposures[0].wcs)["ra"],
                               truth["RA"], atol=1e-9)
    path = tmp_path / "catalogue.fits"
    negative = catalogue.copy()
    negative["OBJECT_ID"] = -negative["OBJECT_ID"] * 10**12
    negative.write(path)
    a = measure(field, bank)
    b = measure(field, bank, catalogue=str(path))
    np.testing.assert_array_equal(b["OBJECT_ID"], negative["OBJECT_ID"])
    assert np.all(np.isfinite(b["G1"]))
    c = measure(field, bank, catalogue=truth["OBJECT_ID", "X", "Y"])
    # Positions equal to 1e-9 deg; the optimiser's end point moves well within the errors.
    np.testing.assert_allclose(c["G1"], a["G1"], atol=0.2 * np.sqrt(np.nanmedian(a["E1_VAR"])))
    with pytest.raises(InvalidArgumentError, match="no WCS"):
        read_catalogue(truth["OBJECT_ID", "X", "Y"])
    with pytest.raises(InvalidArgumentError, match="RA/DEC"):
        read_catalogue(Table({"OBJECT_ID": [1]}))
    with pytest.raises(InvalidArgumentError, match="OBJECT_ID"):
        read_catalogue(Table({"RA": [1.0], "DEC": [1.0]}))
    with pytest.raises(InvalidArgumentError, match="integers"):
        read_catalogue(Table({"OBJECT_ID": [1.5], "RA": [1.0], "DEC": [1.0]}))
    with pytest.raises(InvalidArgumentError, match="cannot be read"):
        read_catalogue(str(tmp_path / "missing.fits"))


def test_galsim_wcs_matches_astropy(field, bank):
    """A GalSim WCS (GSFitsWCS of the same header) maps pixels like astropy in 0-based
    pixels, gives the same Jacobian, and measures identically within rounding."""
    galsim = pytest.importorskip("galsim")
    header = sip_header()
    astropy_wcs = WCS(header)
    adapter = galsim_wcs(galsim.GSFitsWCS(header=header))
    x, y = np.array([0.0, 10.5, 300.0]), np.array([0.0, -20.0, 150.25])
    ra, dec = adapter.pixel_to_world_values(x, y)
    ra_a, dec_a = astropy_wcs.pixel_to_world_values(x, y)
    np.testing.assert_allclose(ra, ra_a, atol=1e-10)
    np.testing.assert_allclose(dec, dec_a, atol=1e-10)
    bx, by = adapter.world_to_pixel_values(ra, dec)
    np.testing.assert_allclose(bx, x, atol=1e-6)
    np.testing.assert_allclose(by, y, atol=1e-6)
    j_g, _ = local_jacobian(adapter, 10.5, -20.0, ra[1], dec[1])
    j_a, _ = local_jacobian(astropy_wcs, 10.5, -20.0, ra[1], dec[1])
    np.testing.assert_allclose(j_g, j_a, atol=1e-9)
    # A GalSim WCS given directly to an exposure is wrapped (image origin 1).
    result, exposures, psfs, catalogue = field
    header = fits.getheader(result.exposures[0].image)
    for key in ("PC1_1", "PC1_2", "PC2_1", "PC2_2"):  # GalSim wants all of them
        header.setdefault(key, 1.0 if key in ("PC1_1", "PC2_2") else 0.0)
    as_galsim = ExposureInput(exposures[0].image, galsim.GSFitsWCS(header=header),
                              zero_point=exposures[0].zero_point, gain=exposures[0].gain,
                              exposure_time=exposures[0].exposure_time, bias=exposures[0].bias)
    a = measure(field, bank, exposures=[exposures[0]], psfs=[psfs[0]])
    b = measure(field, bank, exposures=[as_galsim], psfs=[psfs[0]])
    galaxies = ~result.truth["IS_STAR"]  # (a star's ellipticity is not determined)
    np.testing.assert_allclose(b["G1"][galaxies], a["G1"][galaxies], atol=1e-5)
    np.testing.assert_allclose(b["RA"][galaxies], a["RA"][galaxies], atol=1e-9)


def test_empty_and_duplicate_catalogues(field, bank, tmp_path):
    empty = Table({"OBJECT_ID": np.zeros(0, dtype=int), "RA": np.zeros(0), "DEC": np.zeros(0)})
    table = measure(field, bank, catalogue=empty)
    assert len(table) == 0 and table.colnames == [c[0] for c in COLUMNS]
    write_catalogue(table, tmp_path / "empty.fits")
    assert len(read_catalogue_file(tmp_path / "empty.fits")) == 0
    duplicated = field[3].copy()
    duplicated["OBJECT_ID"][1] = duplicated["OBJECT_ID"][0]
    with pytest.raises(InvalidArgumentError, match="unique"):
        measure(field, bank, catalogue=duplicated)


def test_bad_psfs_give_clear_errors(field):
    psfs = field[2]
    image = psfs[0].image
    with pytest.warns(PSFNormalisationWarning, match="test.psf"):
        unnormalised = psf_variant(psfs, 3.0 * image)
    np.testing.assert_allclose(unnormalised.image, image, rtol=1e-12)
    with pytest.raises(InvalidArgumentError, match="test.psf.*centroid"):
        psf_variant(psfs, np.roll(image, 6, axis=1))
    with pytest.raises(InvalidArgumentError, match="test.psf.*even size"):
        psf_variant(psfs, image[:-1, :-1])
    nan = image.copy()
    nan[3, 3] = np.nan
    with pytest.raises(InvalidArgumentError, match="test.psf.*NaN"):
        psf_variant(psfs, nan)
    with pytest.raises(InvalidArgumentError, match="test.psf.oversampling"):
        PSFInput(image=image, oversampling=2.5, name="test.psf")
    with pytest.raises(InvalidArgumentError, match="test.psf"):
        psf_variant(psfs, np.zeros_like(image))


def test_unusual_but_valid_psfs_measure(field, bank):
    psfs = field[2]
    image = psfs[0].image
    reference = measure(field, bank)
    # Even-sized with its centre given: the same PSF, trimmed by one row and column.
    n = image.shape[0] // 2
    even = psf_variant(psfs, image[:-1, :-1], centre=(n, n))
    table = measure(field, bank, psfs=[even, even])
    np.testing.assert_allclose(table["G1"], reference["G1"], atol=2e-3)
    # A delta function: a legal (if unrealistic) PSF; the rows are finite or flagged.
    delta = np.zeros_like(image)
    delta[n, n] = 1.0
    table = measure(field, bank, psfs=[psf_variant(psfs, delta)] * 2)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    assert_no_unflagged_nan(table)
    # A callable of position gives what the image gives; one that fails flags its rows.
    calls = []

    def psf_at(x, y):
        calls.append((x, y))
        return 2.0 * image  # normalised silently

    table = measure(field, bank, psfs=[PSFInput(function=psf_at)] * 2)
    assert len(calls) == 2 * len(table)
    np.testing.assert_allclose(table["G1"], reference["G1"], atol=1e-9)

    def broken(x, y):
        raise RuntimeError("no PSF here")

    table = measure(field, bank, psfs=[PSFInput(function=broken)] * 2)
    assert np.all(table["FIT_FLAGS"] & ERROR) and len(table) == len(reference)


def test_big_endian_and_fortran_ordered_arrays_give_identical_results(field, bank):
    _, exposures, psfs, _ = field
    reference = measure(field, bank, config=short_chains(150, 30))
    odd = [with_image(e, np.asfortranarray(e.image.astype(">f8")),
                      mask=np.asfortranarray(np.zeros(e.image.shape, dtype=">i2")))
           for e in exposures]
    odd_psfs = [PSFInput(image=np.asfortranarray(p.image.astype(">f8")),
                         oversampling=p.oversampling) for p in psfs]
    np.testing.assert_array_equal(odd_psfs[0].image, psfs[0].image)
    assert odd[0].image.flags.c_contiguous and odd[0].image.dtype.isnative
    table = measure(field, bank, exposures=odd, psfs=odd_psfs, config=short_chains(150, 30))
    assert_tables_identical(reference, table)


def test_exposures_that_disagree_in_size(field, bank):
    _, exposures, _, catalogue = field
    e = exposures[0]
    with pytest.raises(InvalidArgumentError, match="weight: shape"):
        with_image(e, e.image, weight=np.ones((10, 10)))
    with pytest.raises(InvalidArgumentError, match="mask: shape"):
        with_image(e, e.image, mask=np.ones((10, 10)))
    with pytest.raises(InvalidArgumentError, match="segmentation"):
        with_image(e, e.image, segmentation=np.ones((3, 3), dtype=int))
    # A second exposure covering only part of the field: rows for all objects, the ones
    # it misses flagged PARTIAL_COVERAGE and measured on the first exposure alone.
    second = exposures[1]
    half = second.image.shape[1] // 2
    cropped = with_image(second, second.image[:, :half].copy(), wcs=second.wcs)
    table = measure(field, bank, exposures=[e, cropped])
    x, _ = second.wcs.world_to_pixel_values(catalogue["RA"], catalogue["DEC"])
    outside = x > half + 40
    assert outside.any() and (~outside).any()
    partial = (table["FIT_FLAGS"] & PIPELINE_FLAGS["PARTIAL_COVERAGE"]) != 0
    assert np.all(partial[outside]) and np.all(table["NEXP"][outside] == 1)
    assert not np.any(table["FIT_FLAGS"] & ERROR)
    assert_no_unflagged_nan(table)


def test_inconsistent_exposure_inputs_name_the_input(field, tmp_path):
    result, exposures, _, _ = field
    e = exposures[0]
    with pytest.raises(InvalidArgumentError, match="flat.fits.wcs: no celestial"):
        with_image(e, e.image, wcs=WCS(naxis=2), name="flat.fits")  # identity: no sky
    for cd, message in (([[1e-5, 1e-5], [1e-5, 1e-5]], "degenerate"),
                        ([[0.0, 0.0], [0.0, 0.0]], "cannot map")):
        degenerate = WCS(naxis=2)
        degenerate.wcs.ctype = ["RA---TAN", "DEC--TAN"]
        degenerate.wcs.crval = [150.0, 2.0]
        degenerate.wcs.cd = cd
        with pytest.raises(InvalidArgumentError, match=f"flat.fits.wcs: {message}"):
            with_image(e, e.image, wcs=degenerate, name="flat.fits")
    with pytest.raises(InvalidArgumentError, match="wcs: has no"):
        with_image(e, e.image, wcs=object())
    header = fits.getheader(result.exposures[0].image)
    for key in ("ZP", "MAGZP"):
        del header[key]
    path = tmp_path / "nozp.fits"
    fits.writeto(path, e.image, header)
    with pytest.raises(InvalidArgumentError, match="nozp.fits: zero point"):
        load_exposure(path)
    assert load_exposure(path, zero_point=24.0).zero_point == 24.0
    psf_header = fits.getheader(result.psfs[0])
    psf_header["OVERSAMP"] = 2.5
    psf_path = tmp_path / "psf.fits"
    fits.writeto(psf_path, fits.getdata(result.psfs[0]), psf_header)
    with pytest.raises(InvalidArgumentError, match="psf.fits: PSF oversampling"):
        load_psf(psf_path)
    assert load_psf(psf_path, oversampling=3).oversampling == 3
    with pytest.raises(InvalidArgumentError, match="cannot be read as FITS"):
        load_exposure(tmp_path / "missing.fits")
