"""Measuring catalogues on survey exposures (paper Sect. 2.4).

Inputs (:mod:`.inputs`: exposures, PSFs, catalogues, WCS adapters; :mod:`.psf_models`: PSF
models that vary across the field), detection with SEP
(:mod:`.detection`), local WCS (:mod:`.local_wcs`), stamp sizes (:mod:`.stamp_sizing`),
stamps with masks, background and noise (:mod:`.stamps`), friend-of-friend groups
(:mod:`.grouping`), the tasks made of them (:mod:`.tasks`) and the sky tiles that carry
them to the workers (:mod:`.tiles`), exposures read by windows from (multi-extension)
files (:mod:`.fits_windows`, :mod:`.detectors`), the measurement of one group
from an explicit worker context (:mod:`.group_measurement`), rows (:mod:`.rows`), run
directories of finished tiles (:mod:`.checkpoint`), the executors (:mod:`.executor`:
in-process, threads, local processes; :mod:`.dask_executor`: a Dask cluster), progress
and the run summary (:mod:`.progress`), the run itself (:mod:`.run`) and the output
catalogue (:mod:`.catalogue`).

Examples
--------
>>> from lensmc.pipeline import load_exposure, load_psf, detect_and_segment, measure_catalogue
>>> exposures = [load_exposure(f) for f in ("e1.fits", "e2.fits")]      # doctest: +SKIP
>>> psfs = [load_psf(f) for f in ("p1.fits", "p2.fits")]                # doctest: +SKIP
>>> detections, exposures = detect_and_segment(exposures)               # doctest: +SKIP
>>> table = measure_catalogue(exposures, psfs, detections, workers=2)  # doctest: +SKIP
"""

from .catalogue import (
    ALL_FLAGS,
    CHAIN_COLUMNS,
    COLUMNS,
    PIPELINE_FLAGS,
    build_chain_table,
    read_catalogue_file,
    write_catalogue,
)
from .detection import DetectionConfig, DetectionResult, detect, detect_and_segment, \
    remap_segmentation, with_segmentation
from .detectors import open_exposure_file, open_psf_file
from .grouping import friends_of_friends
from .inputs import ExposureInput, GalSimWCS, PSFInput, galsim_wcs, load_exposure, load_psf, \
    read_catalogue
from .local_wcs import local_jacobian, tangent_plane
from .psf_models import GridPSFModel, PIFFModel, PSFExModel, PSFModel, load_psf_model
from .run import PipelineConfig, measure_catalogue

__all__ = [
    "ALL_FLAGS", "CHAIN_COLUMNS", "COLUMNS", "DetectionConfig", "DetectionResult",
    "ExposureInput", "GalSimWCS", "GridPSFModel", "PIFFModel", "PSFExModel", "PSFModel",
    "load_psf_model", "PIPELINE_FLAGS", "PSFInput", "PipelineConfig",
    "build_chain_table", "detect", "detect_and_segment", "friends_of_friends", "galsim_wcs",
    "load_exposure", "load_psf", "local_jacobian", "measure_catalogue", "open_exposure_file",
    "open_psf_file", "read_catalogue",
    "read_catalogue_file", "remap_segmentation", "tangent_plane", "with_segmentation",
    "write_catalogue",
]
