"""Measuring catalogues on survey exposures (paper Sect. 2.4).

Inputs (:mod:`.inputs`), local WCS (:mod:`.local_wcs`), stamps with masks, background and
noise (:mod:`.stamps`), friend-of-friend groups (:mod:`.grouping`), the parallel, resumable
run (:mod:`.run`) and the output catalogue (:mod:`.catalogue`).
"""

from .catalogue import ALL_FLAGS, COLUMNS, PIPELINE_FLAGS, write_catalogue
from .grouping import friends_of_friends
from .inputs import ExposureInput, PSFInput, load_exposure, load_psf
from .local_wcs import local_jacobian, tangent_plane
from .run import PipelineConfig, measure_catalogue

__all__ = [
    "ALL_FLAGS", "COLUMNS", "PIPELINE_FLAGS", "ExposureInput", "PSFInput", "PipelineConfig",
    "friends_of_friends", "load_exposure", "load_psf", "local_jacobian", "measure_catalogue",
    "tangent_plane", "write_catalogue",
]
