"""When a worker process of the local pool dies, only the tile that was running in that
process counts a failed attempt: the tiles the other workers were running, or that were
queued, are run again on the new pool without losing an attempt.

The fault (as in test_pipeline_executor_retries.py): a PSF callable that ends its process
when asked for the PSF at the first object's position, in a worker process only, and is
slow elsewhere (so other tiles are in flight when it strikes). It does so on every attempt, so that tile is flagged after the retries; every other tile must come
back measured, however often the pool broke while it was running or queued.
"""

import multiprocessing
import time

import numpy as np

from lensmc import TemplateBank
from lensmc.pipeline import PIPELINE_FLAGS, PSFInput, PipelineConfig, measure_catalogue
from lensmc.pipeline.executor import RETRIES, _charged
from lensmc.pipeline.inputs import read_catalogue
from lensmc.pipeline.tasks import build_tasks
from lensmc.pipeline.tiles import build_tiles
from test_pipeline_executor import assert_identical, fast, tiny_field
from test_pipeline_executor_retries import DeadlyPSF


class SlowDeadlyPSF(DeadlyPSF):
    """DeadlyPSF, slow everywhere else in a worker process: the other tiles are still
    running, or queued, each time the dying tile ends its process."""

    def __call__(self, x, y):
        if multiprocessing.parent_process() is not None:
            time.sleep(0.2)
        return super().__call__(x, y)


def test_only_the_tile_of_the_dead_process_is_charged():
    # Tiles 0 and 1 were running (in pids 11 and 12), tile 2 was queued; 11 died.
    assert _charged([0, 1, 2], {0: 11, 1: 12, 2: 0}, {11}) == {0}
    # Both died by themselves: both running tiles are charged, the queued one is not.
    assert _charged([0, 1, 2], {0: 11, 1: 12, 2: 0}, {11, 12}) == {0, 1}
    # No culprit can be named (e.g. killed from outside by SIGTERM): every running tile.
    assert _charged([0, 1, 2], {0: 11, 1: 12, 2: 0}, set()) == {0, 1}
    # A culprit that was running none of the lost tiles does not blame the others either.
    assert _charged([1, 2], {1: 12, 2: 0}, {11}) == {1}
    # Nothing was running (a worker died outside any tile): every lost tile, so that a
    # pool that keeps breaking still ends the run.
    assert _charged([1, 2], {}, {11}) == {1, 2}


def test_a_dying_tile_costs_no_attempt_to_the_tiles_beside_it(tmp_path):
    exposures, psfs, catalogue, _ = tiny_field(tmp_path / "field")
    log = tmp_path / "deaths.txt"
    x, y = exposures[0].wcs.world_to_pixel_values(catalogue["RA"][0], catalogue["DEC"][0])
    deadly = [PSFInput(function=SlowDeadlyPSF(p.image, float(x), float(y), log) if k == 0 else None,
                       image=None if k == 0 else p.image, oversampling=p.oversampling)
              for k, p in enumerate(psfs)]
    bank, config = TemplateBank(), PipelineConfig(tile_size=10.0)

    def run(**options):
        return measure_catalogue(exposures, deadly, catalogue, measure_config=fast(),
                                 bank=bank, config=config, progress=False, **options)

    reference = run()  # in this process the PSF never kills
    table = run(workers=2)
    assert log.read_text().count("died") == RETRIES + 1
    assert list(table["OBJECT_ID"]) == list(reference["OBJECT_ID"])
    # The rows of the dying tile, as the run tiles the catalogue.
    cat = read_catalogue(catalogue, wcs=exposures[0].wcs)
    tiles = build_tiles(build_tasks(cat, config.r_friend, config.max_group_size), cat,
                        config.tile_size)
    assert len(tiles) >= 3  # other tiles run, and wait, beside the dying one
    dying = next(tile for tile in tiles if any(0 in t.members for t in tile))
    expected = sorted(m for t in dying for m in t.members)
    failed = (np.asarray(table["FIT_FLAGS"]) & PIPELINE_FLAGS["MEASUREMENT_ERROR"]) != 0
    assert list(np.flatnonzero(failed)) == expected
    assert_identical(reference[~failed], table[~failed])
