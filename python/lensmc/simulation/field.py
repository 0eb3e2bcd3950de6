"""Simulating patches: population, shear, clones, PSF, exposures and the truth catalogue.

For each patch: one constant shear g of modulus |g| and random angle; one PSF (the user's,
the constant model, or a model with a random ellipticity); a population of galaxies and
stars at positions given by the layout. Each clone of the patch rotates the galaxies'
intrinsic ellipticities and shares everything else; the shear turns the intrinsic
ellipticity ε into ε_s = (ε + g)/(1 + g* ε) and scales r_e to keep the area (stars are
not sheared). Each clone is observed in the patch's exposures, each with its own dither,
WCS and noise.

Random numbers come from independent streams, each seeded from (seed, patch, stream, ...)
by numpy's SeedSequence: the scene of a patch (shear, PSF, population, layout, dithers)
from (seed, patch, 0) and the noise of an exposure from (seed, patch, 1, clone, exposure).
A patch's files therefore depend only on the seed and the configuration, not on how many
other patches are simulated or in which order, and the same seed gives identical files.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt
from astropy.table import Table, vstack

from .._arrays import ComplexArray, FloatArray
from ..errors import InvalidArgumentError
from ..rendering import TemplateBank
from .config import InstrumentConfig, SimulationConfig
from .galsim_profiles import GalSimStampRenderer
from .layout import place_objects
from .noise import background_adu, background_variance_adu, bias_adu, expose
from .population import Sources, draw_sources
from .psf_field import PSFField, write_psf_grid
from .psf_models import PSFImage, diffraction_psf, load_psf
from .scene import LensMCStampRenderer, StampRenderer, paint_exposure, stamp_sizes
from .shear import random_shear, rotate_ellipticity, shear_ellipticity, sheared_size
from .wcs import dither_offsets, exposure_wcs, local_jacobians
from .writer import write_exposure, write_psf, write_truth, write_weight

__all__ = ["ExposureFiles", "SimulationResult", "simulate_field"]

_SCENE_STREAM, _NOISE_STREAM, _PSF_STREAM = 0, 1, 2

#: One exposure's WCS, the objects' pixel positions in it and their local Jacobians.
_Frame = Tuple[Any, FloatArray, FloatArray, FloatArray]


@dataclass
class ExposureFiles:
    """The files of one simulated exposure."""

    patch: int
    clone: int
    exposure: int
    image: Path
    weight: Path
    psf: Path  # the exposure's truth PSF: the patch's image, or its own grid if it varies


@dataclass
class SimulationResult:
    """What :func:`simulate_field` wrote.

    Attributes
    ----------
    output_dir : pathlib.Path
    exposures : list of ExposureFiles
        In the order (patch, clone, exposure).
    psfs : list of pathlib.Path
        One PSF file per patch (with a PSF that varies across the field: the PSF at the
        centre of the patch's first exposure; each exposure's truth PSF grid is its
        ExposureFiles.psf).
    truth_path, config_path : pathlib.Path
        The truth catalogue (FITS) and the configuration with the seed (JSON).
    truth : astropy.table.Table
        The truth catalogue: one row per object and clone (columns in :func:`simulate_field`).
    """

    output_dir: Path
    exposures: List[ExposureFiles]
    psfs: List[Path]
    truth_path: Path
    config_path: Path
    truth: Table


def simulate_field(config: Optional[SimulationConfig] = None,
                   output_dir: Union[str, "os.PathLike[str]"] = ".", seed: int = 0,
                   workers: Optional[int] = None) -> SimulationResult:
    """Simulate patches of Euclid-VIS-like exposures with known shear.

    Parameters
    ----------
    config : SimulationConfig, optional
        Defaults to ``SimulationConfig()``: one grid patch of 100 galaxies and 20 stars,
        4 clones, 4 exposures.
    output_dir : path-like
        Created if needed; existing files of the same names are overwritten.
    seed : int
        Non-negative seed of every random number of the run.
    workers : int, optional
        Threads that paint, expose and write exposures concurrently; default: the number
        of CPUs (at most 8). The files do not depend on it.

    Returns
    -------
    SimulationResult

    Notes
    -----
    Files: ``patchPPP_cloneC_expE.fits`` (image, ADU), ``patchPPP_cloneC_expE_weight.fits``,
    ``patchPPP_psf.fits``, ``truth.fits`` and ``config.json`` (header keys in
    :mod:`lensmc.simulation.writer`); with ``psf.field_variation = "optical"`` also
    ``patchPPP_expE_psf.fits``, the truth PSF grid of exposure E (shared by the clones,
    which are observed through the same optics; :mod:`lensmc.simulation.psf_field`).

    Truth columns: OBJECT_ID (unique, from 1), SOURCE_ID (the object within its patch,
    shared by its clones), PATCH_ID, CLONE_ID, IS_STAR, RA and DEC (deg), X and Y (0-based
    pixel position in each exposure, one entry per exposure), G1 and G2 (the patch's
    shear), E1_INTRINSIC, E2_INTRINSIC (after the clone's rotation), E1_SHEARED,
    E2_SHEARED (as rendered), RE_INTRINSIC and RE (rendered disc scale length, arcsec),
    BULGE_FRAC, MAG, FLUX (e-/s), STAMP_SIZE (pixels), PSF_E1 and PSF_E2 (the patch PSF's
    adaptive-moment ellipticity; for a PSF varying across the field, that of the PSF at the
    object's position, averaged over its exposures). Ellipticities and shears are on the tangent plane (u
    west, v north), which is the pixel frame of these images.
    """
    config = SimulationConfig() if config is None else config
    config.validate()
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidArgumentError(f"seed: expected a non-negative integer, got {seed!r}")
    seed = int(seed)
    if workers is None:
        workers = min(8, os.cpu_count() or 1)
    elif not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InvalidArgumentError(f"workers: expected a positive integer, got {workers!r}")
    directory = Path(output_dir)
    directory.mkdir(parents=True, exist_ok=True)
    model = config.galaxy_model
    bank = TemplateBank(disc_truncation=model.disc_truncation,
                        bulge_sersic_index=model.bulge_sersic_index,
                        bulge_size_ratio=model.bulge_size_ratio,
                        bulge_truncation=model.bulge_truncation)
    shared_psf: Optional[PSFImage] = None
    if config.psf.file is not None:
        shared_psf = load_psf(config.psf.file, config.psf.oversampling)
    elif config.psf.variation == "constant" and config.psf.field_variation == "none":
        shared_psf = diffraction_psf(config.psf, config.psf.e1, config.psf.e2,
                                     config.instrument.pixel_scale)
    exposures: List[ExposureFiles] = []
    psfs: List[Path] = []
    tables: List[Table] = []
    first_id = 1
    fields: Dict[Tuple[float, ...], PSFField] = {}  # shared between patches when identical
    for patch in range(config.n_patches):
        files, psf_path, table = _simulate_patch(patch, config, seed, bank, shared_psf,
                                                 directory, first_id, workers, fields)
        exposures += files
        psfs.append(psf_path)
        tables.append(table)
        first_id += len(table)
    truth = vstack(tables, metadata_conflicts="silent")
    truth.meta.update({"SEED": seed, "NPATCH": config.n_patches, "NCLONE": config.shear.n_clones})
    truth_path = directory / "truth.fits"
    write_truth(truth_path, truth)
    config_path = directory / "config.json"
    config_path.write_text(json.dumps({"seed": seed, "config": config.to_dict()}, indent=2,
                                      sort_keys=True) + "\n")
    return SimulationResult(directory, exposures, psfs, truth_path, config_path, truth)


def _rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _psf_fields(config: SimulationConfig, seed: int, patch: int, shape: Tuple[int, int],
                e1: float, e2: float, cache: Dict[Tuple[float, ...], PSFField],
                ) -> List[PSFField]:
    """The PSF field of each exposure of a patch; identical fields are computed once."""
    fields = []
    for exposure in range(config.instrument.n_exposures):
        offsets = np.zeros(5)
        if config.psf.exposure_jitter > 0:
            offsets = _rng(seed, patch, _PSF_STREAM, exposure).normal(
                0.0, config.psf.exposure_jitter, 5)
        key = (float(shape[0]), float(shape[1]), e1, e2, *map(float, offsets))
        if key not in cache:
            cache[key] = PSFField(config.psf, shape, config.instrument.pixel_scale, e1, e2,
                                  offsets)
        fields.append(cache[key])
    return fields


def _simulate_patch(patch: int, config: SimulationConfig, seed: int, bank: TemplateBank,
                    psf: Optional[PSFImage], output_dir: Path, first_id: int, workers: int,
                    field_cache: Dict[Tuple[float, ...], PSFField],
                    ) -> Tuple[List[ExposureFiles], Path, Table]:
    """Simulate and write one patch; return its exposure files, PSF path and truth rows."""
    inst, layout = config.instrument, config.layout
    rng = _rng(seed, patch, _SCENE_STREAM)
    g = random_shear(config.shear.magnitude, rng)
    optical = config.psf.field_variation == "optical"
    e_model = (config.psf.e1, config.psf.e2)
    if psf is None and config.psf.variation == "random":
        e_model = (rng.uniform(*config.psf.e1_range), rng.uniform(*config.psf.e2_range))
    if psf is None and not optical:
        psf = diffraction_psf(config.psf, *e_model, inst.pixel_scale)
    n_stars = layout.n_stars
    if n_stars is None:
        n_stars = round(layout.n_galaxies * layout.star_density / layout.galaxy_density)
    sources = draw_sources(layout.n_galaxies, n_stars, config.population, inst.zero_point, rng)
    psf_size = config.psf.size if psf is None else max(psf.image.shape)
    oversampling = config.psf.oversampling if psf is None else psf.oversampling
    shape, x_ref, y_ref = place_objects(layout, sources.re, config.galaxy_model, psf_size,
                                        oversampling, inst.pixel_scale, rng)
    dithers = dither_offsets(inst.n_exposures, inst.dither, rng)

    ra, dec = exposure_wcs(shape, inst.centre, inst.pixel_scale).wcs_pix2world(x_ref, y_ref, 0)
    frames: List[_Frame] = []
    for dither in dithers:
        wcs = exposure_wcs(shape, inst.centre, inst.pixel_scale, dither)
        x, y = wcs.wcs_world2pix(ra, dec, 0)
        frames.append((wcs, x, y, local_jacobians(wcs, x, y)))
    fields: List[Optional[PSFField]] = [None] * inst.n_exposures
    psf_e: Optional[Tuple[FloatArray, FloatArray]] = None
    if optical:
        optics = _psf_fields(config, seed, patch, shape, *e_model, field_cache)
        fields = list(optics)
        psf = optics[0].psf_image()
        psf_e = _field_ellipticities(optics, frames)
    assert psf is not None

    renderer: StampRenderer
    if config.galaxy_model.renderer == "galsim":
        renderer = GalSimStampRenderer(psf, config.galaxy_model, bank.config.bulge_sersic_b)
    else:
        renderer = LensMCStampRenderer(bank, psf)
    psf_path = output_dir / f"patch{patch:03d}_psf.fits"
    write_psf(psf_path, psf, inst, config.psf, patch)
    exposure_psfs = [psf_path] * inst.n_exposures
    for exposure, psf_field in enumerate(fields):
        if psf_field is not None:
            exposure_psfs[exposure] = output_dir / f"patch{patch:03d}_exp{exposure}_psf.fits"
            write_psf_grid(exposure_psfs[exposure], psf_field, inst, config.psf.grid_spacing,
                           {"PATCH": patch, "EXPNUM": exposure, "SEED": seed})

    galaxy = ~sources.is_star
    electrons = sources.flux * inst.exposure_time
    jobs: List[_Job] = []
    tables: List[Table] = []
    for clone in range(config.shear.n_clones):
        e_int = rotate_ellipticity(sources.e1 + 1j * sources.e2, clone, config.shear.n_clones)
        e_obs = np.where(galaxy, shear_ellipticity(e_int, g), 0.0)
        re = sheared_size(sources.re, e_int, e_obs)
        sizes = stamp_sizes(re, psf_size, psf.oversampling, inst.pixel_scale)
        objects = (sizes, electrons, e_obs.real, e_obs.imag, re, sources.bulge_fraction)
        for exposure, (frame, dither) in enumerate(zip(frames, dithers)):
            stem = output_dir / f"patch{patch:03d}_clone{clone}_exp{exposure}"
            files = ExposureFiles(patch, clone, exposure, stem.with_suffix(".fits"),
                                  stem.with_name(stem.name + "_weight.fits"),
                                  exposure_psfs[exposure])
            info = {"PATCH": patch, "CLONE": clone, "EXPNUM": exposure,
                    "DITHX": (float(dither[0]), "dither along x, pixels"),
                    "DITHY": (float(dither[1]), "dither along y, pixels"),
                    "PSFFILE": exposure_psfs[exposure].name, "SEED": seed}
            psf_field = fields[exposure]
            jobs.append((files, info, shape, renderer, frame, objects, inst,
                         _rng(seed, patch, _NOISE_STREAM, clone, exposure),
                         None if psf_field is None else psf_field.at))
        tables.append(_truth_rows(sources, patch, clone, first_id + clone * len(sources), ra,
                                  dec, frames, g, e_int, e_obs, re, sizes, psf, inst, psf_e))
    # GalSim's caches are not meant for concurrent use; our renderer and numpy's generators
    # (one per exposure) are, and each job writes its own files, so threads change nothing
    # in the output.
    workers = 1 if config.galaxy_model.renderer == "galsim" else workers
    with ThreadPoolExecutor(max_workers=workers) as pool:
        written = list(pool.map(_observe, jobs))
    return written, psf_path, vstack(tables, metadata_conflicts="silent")


def _field_ellipticities(fields: List[PSFField], frames: List[_Frame],
                         ) -> Tuple[FloatArray, FloatArray]:
    """Each object's PSF ellipticity at its position, averaged over the exposures."""
    e = np.zeros((len(frames[0][1]), 2))
    for psf_field, (_, x, y, _) in zip(fields, frames):
        e += np.array([psf_field.ellipticity(a, b) for a, b in zip(x, y)]).reshape(-1, 2)
    e /= len(fields)
    return e[:, 0], e[:, 1]


#: Everything one thread needs to paint, expose and write an exposure.
_Job = Tuple[ExposureFiles, Dict[str, Any], Tuple[int, int], StampRenderer, _Frame,
             Tuple[npt.NDArray[np.int_], FloatArray, FloatArray, FloatArray, FloatArray,
                   FloatArray], InstrumentConfig, np.random.Generator,
             Optional[Callable[[float, float], FloatArray]]]


def _observe(job: _Job) -> ExposureFiles:
    """Paint, expose and write one exposure and its weight map."""
    files, info, shape, renderer, (wcs, x, y, jacobians), objects, inst, rng, psf_at = job
    sizes, electrons, e1, e2, re, bulge_fraction = objects
    image = paint_exposure(shape, renderer, x, y, jacobians, sizes, electrons, e1, e2, re,
                           bulge_fraction, psf_at)
    write_exposure(files.image, expose(image, inst, rng), wcs, inst, bias_adu(inst),
                   background_adu(inst), info)
    write_weight(files.weight, np.full(shape, 1.0 / background_variance_adu(inst)), wcs, inst,
                 info)
    return files


def _truth_rows(sources: Sources, patch: int, clone: int, first_id: int, ra: FloatArray,
                dec: FloatArray, frames: List[_Frame], g: complex, e_int: ComplexArray,
                e_obs: ComplexArray, re: FloatArray, sizes: npt.NDArray[np.int_], psf: PSFImage,
                inst: InstrumentConfig,
                psf_e: Optional[Tuple[FloatArray, FloatArray]] = None) -> Table:
    n = len(sources)
    table = Table()
    table["OBJECT_ID"] = np.arange(first_id, first_id + n, dtype=np.int64)
    table["SOURCE_ID"] = np.arange(n, dtype=np.int64)
    table["PATCH_ID"] = np.full(n, patch, dtype=np.int32)
    table["CLONE_ID"] = np.full(n, clone, dtype=np.int16)
    table["IS_STAR"] = sources.is_star
    table["RA"] = np.asarray(ra)
    table["DEC"] = np.asarray(dec)
    table["X"] = np.stack([frame[1] for frame in frames], axis=1)
    table["Y"] = np.stack([frame[2] for frame in frames], axis=1)
    table["G1"] = np.full(n, g.real)
    table["G2"] = np.full(n, g.imag)
    table["E1_INTRINSIC"] = e_int.real
    table["E2_INTRINSIC"] = e_int.imag
    table["E1_SHEARED"] = e_obs.real
    table["E2_SHEARED"] = e_obs.imag
    table["RE_INTRINSIC"] = sources.re
    table["RE"] = re
    table["BULGE_FRAC"] = sources.bulge_fraction
    table["MAG"] = sources.magnitude
    table["FLUX"] = sources.flux
    table["STAMP_SIZE"] = sizes.astype(np.int32)
    table["PSF_E1"] = np.full(n, psf.e1) if psf_e is None else psf_e[0]
    table["PSF_E2"] = np.full(n, psf.e2) if psf_e is None else psf_e[1]
    for name, unit in (("RA", "deg"), ("DEC", "deg"), ("X", "pix"), ("Y", "pix"),
                       ("RE_INTRINSIC", "arcsec"), ("RE", "arcsec"), ("MAG", "mag"),
                       ("STAMP_SIZE", "pix")):
        table[name].unit = unit
    # FITS has no unit for electrons: the flux unit goes into the header instead.
    table.meta.update({"FLUXUNIT": "e-/s", "ZP": inst.zero_point, "PIXSCALE": inst.pixel_scale,
                       "EXPTIME": inst.exposure_time, "NEXP": inst.n_exposures})
    return table
