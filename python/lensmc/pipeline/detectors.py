"""Exposures delivered as multi-extension FITS files: one image HDU per detector.

:func:`open_exposure_file` opens an image file (one image or a MEF) as one
:class:`~.inputs.ExposureInput` per detector, each with its own WCS and with its pixels,
weights, masks and segmentation read by windows from the files (:mod:`.fits_windows`), so
nothing of the exposure is held in memory. The detectors of one file share a ``frame``
(the exposure), so coverage counts exposures, not detectors; a group is measured on every
detector of every exposure whose pixels hold its centre, an object in a gap or off every
detector is flagged OFF_IMAGE, and near an edge the stamp holds the pixels that exist.

Weights (or rms), masks, good-pixel masks and segmentation maps follow the image's HDU
layout: matched by EXTNAME when every image HDU has one, else by order. :func:`open_psf_file`
reads one PSF image for every detector, or one per detector in the same layout;
:func:`detector_psfs` also takes a PIFF model whose chips are the detectors, or one model
file (PSFEx, PIFF, grid, image) per detector, each evaluated in its detector's pixels. A
layout that does not match (another number of detectors, an EXTNAME missing, another shape)
is an :class:`~lensmc.errors.InvalidArgumentError` naming the file and the HDU.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np
from astropy.io import fits
from astropy.wcs import WCS

from ..errors import InvalidArgumentError
from .fits_files import open_fits
from .fits_windows import FitsWindow, MaskUnion
from .inputs import ZERO_POINT_KEYS, ExposureInput, PSFInput, _header_number
from .psf_models import PSFModel

__all__ = ["Detector", "DetectorPSF", "image_layout", "open_exposure_file", "open_psf_file",
           "detector_psfs", "detector_count"]


@dataclass(frozen=True)
class Detector:
    """One image HDU of a file: its index, EXTNAME ('' when none) and (ny, nx) shape."""

    index: int
    name: str
    shape: Tuple[int, int]

    def label(self) -> str:
        return f"HDU {self.index}" + (f" ({self.name})" if self.name else "")


def _image_hdus(hdus: fits.HDUList) -> List[Detector]:
    found = []
    for index, hdu in enumerate(hdus):
        header = hdu.header
        if hdu.is_image and header.get("NAXIS", 0) == 2:
            found.append(Detector(index, str(header.get("EXTNAME", "")).strip(),
                                  (int(header["NAXIS2"]), int(header["NAXIS1"]))))
    return found


def image_layout(path: str, what: str = "--image") -> List[Detector]:
    """The 2-D image HDUs of a FITS file, in file order.

    Raises
    ------
    InvalidArgumentError
        If the file cannot be read, or has no 2-D image HDU.
    """
    with open_fits(path, what) as hdus:
        detectors = _image_hdus(hdus)
    if not detectors:
        raise InvalidArgumentError(f"{what} {path}: no 2-D image HDU")
    return detectors


def _matched(image_path: str, layout: Sequence[Detector], path: str,
             what: str) -> List[Detector]:
    """The HDUs of `path` matching `layout` one to one (EXTNAME, else order), same shapes."""
    theirs = image_layout(path, what)
    by_name = all(d.name for d in layout)
    if by_name and all(d.name for d in theirs):
        names = {d.name: d for d in theirs}
        matched = []
        for d in layout:
            if d.name not in names:
                raise InvalidArgumentError(f"{what} {path}: no image HDU with EXTNAME "
                                           f"{d.name!r} (detector {d.label()} of {image_path})")
            matched.append(names[d.name])
    else:
        if len(theirs) != len(layout):
            raise InvalidArgumentError(f"{what} {path}: {len(theirs)} image HDU(s), the image "
                                       f"{image_path} has {len(layout)} detector(s)")
        matched = list(theirs)
    for d, m in zip(layout, matched):
        if m.shape != d.shape:
            raise InvalidArgumentError(f"{what} {path}: {m.label()} has shape {m.shape}, "
                                       f"detector {d.label()} of {image_path} has {d.shape}")
    return matched


def _maps(image_path, layout, path, kind, what):
    if path is None:
        return [None] * len(layout)
    return [FitsWindow(path, m.index, m.shape, kind)
            for m in _matched(image_path, layout, str(path), what)]


def open_exposure_file(path: str, weight: Optional[str] = None, rms: Optional[str] = None,
                       mask: Optional[str] = None, good_mask: Optional[str] = None,
                       segmentation: Optional[str] = None, gain: Optional[float] = None,
                       exposure_time: Optional[float] = None,
                       zero_point: Optional[float] = None,
                       bias: Optional[float] = None) -> List[ExposureInput]:
    """One windowed ExposureInput per detector (image HDU) of the FITS file `path`.

    Header values are read from each detector's header, then the primary header; the
    keyword arguments override both. The maps are file paths with the image's layout.

    Raises
    ------
    InvalidArgumentError
        Naming the file and HDU: unreadable files, a map whose layout or shapes differ
        from the image's, an unusable WCS or header value.
    """
    path = str(path)
    layout = image_layout(path)
    weights = _maps(path, layout, weight, "weight", "--weight")
    rmss = _maps(path, layout, rms, "rms", "--rms")
    masks = _maps(path, layout, mask, "mask", "--mask")
    goods = _maps(path, layout, good_mask, "good", "--good-mask")
    segs = _maps(path, layout, segmentation, "segmentation", "--segmentation")
    exposures = []
    with open_fits(path, "--image") as hdus:
        primary = hdus[0].header
        for k, d in enumerate(layout):
            header = hdus[d.index].header
            name = path if len(layout) == 1 else f"{path}[{d.name or d.index}]"
            # The detector's own keys win over the primary header's.
            merged = {key: (header[key] if key in header else primary[key])
                      for key in ("GAIN", "EXPTIME", "BIAS", *ZERO_POINT_KEYS)
                      if key in header or key in primary}

            def number(keys, override, what, default=None):
                return _header_number(merged, keys, override, f"{name}: {what}", default)

            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    wcs = WCS(header)
            except Exception as error:
                raise InvalidArgumentError(f"{name}: cannot read a WCS from {d.label()} "
                                           f"({error})") from None
            bad = masks[k]
            if goods[k] is not None:
                bad = goods[k] if bad is None else MaskUnion(bad, goods[k])
            exposures.append(ExposureInput(
                image=FitsWindow(path, d.index, d.shape, "image"), wcs=wcs,
                gain=number(("GAIN",), gain, "gain", 1.0),
                exposure_time=number(("EXPTIME",), exposure_time, "exposure time", 1.0),
                zero_point=number(ZERO_POINT_KEYS, zero_point, "zero point"),
                bias=number(("BIAS",), bias, "bias", 0.0),
                weight=weights[k], rms=rmss[k], mask=bad, segmentation=segs[k],
                name=name, frame=path))
    return exposures


def _psf_hdus(path: str, layout: Sequence[Detector], image: str) -> List[Detector]:
    """The PSF HDUs of `path` for the detectors of `layout`: one for all, else one per
    detector matched by EXTNAME (when both sides name every HDU) or by order."""
    theirs = image_layout(path, "--psf")
    if len(theirs) == 1:
        return theirs * len(layout)
    if len(theirs) != len(layout):
        raise InvalidArgumentError(f"--psf {path}: {len(theirs)} image HDU(s); give one PSF "
                                   f"or one per detector ({len(layout)}) of {image}")
    if all(d.name for d in layout) and all(d.name for d in theirs):
        names = {d.name: d for d in theirs}
        for d in layout:
            if d.name not in names:
                raise InvalidArgumentError(f"--psf {path}: no image HDU with EXTNAME "
                                           f"{d.name!r} (detector {d.label()} of {image})")
        return [names[d.name] for d in layout]
    return list(theirs)


def open_psf_file(path: str, detectors: "int | Sequence[Detector]",
                  oversampling: Optional[int] = None, image: str = "") -> List[PSFInput]:
    """The PSF images of a file's detectors: one image HDU for all, or one per detector.

    Parameters
    ----------
    path : str
    detectors : int or sequence of Detector
        The image's detectors (:func:`image_layout`), to match the PSF HDUs by EXTNAME when
        both files name every HDU, else by order; or only their number (by order).
    oversampling : int, optional
        Overrides each HDU's OVERSAMP.
    image : str
        The image file, named in messages.

    Raises
    ------
    InvalidArgumentError
        If the file has neither one nor one image HDU per detector, or lacks a detector's
        EXTNAME (naming the file and the HDU).
    """
    layout = (list(detectors) if not isinstance(detectors, int)
              else [Detector(k, "", (0, 0)) for k in range(detectors)])
    chosen = _psf_hdus(str(path), layout, image)
    psfs: dict = {}
    with open_fits(str(path), "--psf") as hdus:
        for d in chosen:
            if d.index in psfs:
                continue
            header = hdus[d.index].header
            label = f"{path}[{d.name or d.index}]" if len(set(chosen)) > 1 else str(path)
            factor = _header_number(header, ("OVERSAMP",), oversampling,
                                    f"{label}: PSF oversampling")
            if not np.isfinite(factor) or factor != int(factor) or factor < 1:
                raise InvalidArgumentError(f"{label}: PSF oversampling must be a positive "
                                           f"integer, got {factor:g}")
            centre = None
            if "PSFCX" in header and "PSFCY" in header:
                centre = (float(header["PSFCX"]), float(header["PSFCY"]))
            psfs[d.index] = PSFInput(image=np.array(hdus[d.index].data, dtype=np.float64),
                                     oversampling=int(factor), centre=centre, name=label)
    return [psfs[d.index] for d in chosen]


def detector_psfs(paths: Sequence[str], image: str, oversampling: Sequence[Optional[int]]
                  ) -> List[Any]:
    """The PSF of every detector of the image file `image`, from its ``--psf`` files.

    Parameters
    ----------
    paths : sequence of str
        One file for the image: a FITS PSF image file (one HDU for all detectors, or one
        per detector, matched by EXTNAME or order: :func:`open_psf_file`), a PIFF file
        whose chips are the detectors (in order), or, for a single detector, any model
        file (:func:`~.psf_models.load_psf_model`); or one file of any kind per detector,
        in HDU order.
    image : str
    oversampling : sequence of int or None
        One per path (the ``--oversampling`` of each).

    Returns
    -------
    list
        One PSFInput or PSFModel per detector.

    Raises
    ------
    InvalidArgumentError
        When the files do not match the image's detectors (naming the file and the HDU).
    """
    from .psf_models import PIFFModel, _kind, load_psf_model

    layout = image_layout(str(image))
    if len(paths) == len(layout) and len(paths) > 1:
        return [load_psf_model(p, oversampling=o) for p, o in zip(paths, oversampling)]
    if len(paths) != 1:
        raise InvalidArgumentError(f"--psf: give one file for {image} or one per detector "
                                   f"({len(layout)}), got {len(paths)}")
    [path], [factor] = paths, oversampling
    kind = _kind(path)
    if kind == "image":
        return open_psf_file(path, layout, oversampling=factor, image=str(image))
    model = load_psf_model(path, oversampling=factor)
    if len(layout) == 1:
        return [model]
    if isinstance(model, PIFFModel):
        chips = model.chips()
        if len(chips) != len(layout):
            raise InvalidArgumentError(f"--psf {path}: a PIFF model of {len(chips)} chip(s); "
                                       f"{image} has {len(layout)} detectors "
                                       f"({layout[min(len(chips), len(layout) - 1)].label()} "
                                       f"has no chip)")
        return [DetectorPSF(model, chip, f"{path}[chip {chip}]") for chip in chips]
    raise InvalidArgumentError(f"--psf {path}: a {kind} model describes one detector, and "
                               f"{image} has {len(layout)}; give one --psf file per detector "
                               f"(in HDU order) or a multi-extension PSF image file")


def detector_count(path: str) -> int:
    """How many detectors (2-D image HDUs) the FITS file `path` holds."""
    return len(image_layout(str(path)))


class DetectorPSF(PSFModel):
    """One detector (chip) of a multi-detector PSF model, as a model of its own.

    The measurement asks each exposure's PSF at a position of that exposure's pixels; a
    detector is an exposure of the run, so this view answers with `model` evaluated on
    `detector` (a PIFF chipnum).

    Parameters
    ----------
    model : PSFModel
    detector : int
        The chip passed to `model`.
    name : str
    """

    def __init__(self, model: PSFModel, detector: int, name: str) -> None:
        self.model, self.detector, self.name = model, detector, name
        self.oversampling = model.oversampling
        self.pixel_response = model.pixel_response

    @property
    def native_oversampling(self) -> Optional[float]:
        return self.model.native_oversampling

    def valid(self, x: float, y: float, detector: Optional[int] = None) -> bool:
        return self.model.valid(x, y, self.detector)

    def _evaluate(self, x: float, y: float, detector: Optional[int]) -> np.ndarray:
        return self.model._evaluate(x, y, self.detector)

    def reference_position(self) -> Tuple[float, float]:
        return self.model.reference_position()

    def sample_positions(self) -> np.ndarray:
        return self.model.sample_positions()
