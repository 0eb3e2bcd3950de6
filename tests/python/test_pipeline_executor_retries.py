"""The local pool of processes (:class:`lensmc.pipeline.executor.LocalPoolExecutor`) when a
worker process dies: the tiles it held are run again on a new pool, and a tile that kills
its worker every time comes back flagged MEASUREMENT_ERROR after the retries, every other
row as in a run without faults.

The fault: a PSF callable that ends its process (``os._exit``) when asked for the PSF at
the first object's position, in a worker process only.
"""

import multiprocessing
import os

import numpy as np

from lensmc import TemplateBank
from lensmc.pipeline import PIPELINE_FLAGS, PSFInput, PipelineConfig, measure_catalogue
from lensmc.pipeline.executor import RETRIES
from test_pipeline_executor import assert_identical, fast, tiny_field


class DeadlyPSF:
    """The PSF image everywhere, except at (x, y) in a worker process: the process dies."""

    def __init__(self, image, x, y, log):
        self.image, self.x, self.y, self.log = image, x, y, str(log)

    def __call__(self, x, y):
        if multiprocessing.parent_process() is not None and \
                abs(x - self.x) < 3 and abs(y - self.y) < 3:
            with open(self.log, "a") as handle:
                handle.write("died\n")
            os._exit(1)
        return self.image


def test_a_tile_that_kills_its_worker_is_retried_then_flagged(tmp_path):
    exposures, psfs, catalogue, _ = tiny_field(tmp_path / "field")
    log = tmp_path / "deaths.txt"
    x, y = exposures[0].wcs.world_to_pixel_values(catalogue["RA"][0], catalogue["DEC"][0])
    deadly = [PSFInput(function=DeadlyPSF(p.image, float(x), float(y), log) if k == 0 else None,
                       image=None if k == 0 else p.image, oversampling=p.oversampling)
              for k, p in enumerate(psfs)]
    bank, config = TemplateBank(), PipelineConfig(tile_size=10.0)

    def run(psf_list, **options):
        return measure_catalogue(exposures, psf_list, catalogue, measure_config=fast(),
                                 bank=bank, config=config, progress=False, **options)

    reference = run(deadly)  # in this process the PSF never kills
    table = run(deadly, workers=2)
    assert log.read_text().count("died") == RETRIES + 1
    assert list(table["OBJECT_ID"]) == list(reference["OBJECT_ID"])
    failed = (np.asarray(table["FIT_FLAGS"]) & PIPELINE_FLAGS["MEASUREMENT_ERROR"]) != 0
    assert failed[0] and failed.sum() < len(table)
    assert_identical(reference[~failed], table[~failed])
