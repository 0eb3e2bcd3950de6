"""Sky tiles as the unit of work: the fixed grid, and catalogues that do not depend on the
tile size (10", 60", the whole field), on the executor, or on the order of the tiles."""

import numpy as np
import pytest

from lensmc.errors import InvalidArgumentError
from lensmc.pipeline import PipelineConfig, measure_catalogue
from lensmc.pipeline.tasks import build_tasks
from lensmc.pipeline.tiles import build_tiles, tile_cell

from pipeline_helpers import assert_tables_identical, fast


def test_cells_are_fixed_on_the_sky_and_about_tile_size_wide():
    # Points 0.4 tile apart in Dec share a band only when no band edge lies between them.
    size = 60.0
    side = size / 3600
    band, column = tile_cell(150.0, 2.0, size)
    assert tile_cell(150.0, -90 + (band + 0.1) * side, size)[0] == band
    assert tile_cell(150.0, -90 + (band + 1.1) * side, size)[0] == band + 1
    # Along RA at Dec 60 deg the cells are `size` wide on the sky: 1/cos(60) = 2x in RA.
    cells = {tile_cell(10.0 + k * 0.1 * side, 60.0, size)[1] for k in range(40)}
    assert len(cells) in (2, 3)  # 4 cells of RA width = 2 cells on the sky
    # RA wraps: 359.99999 and 0.00001 are in the last and first columns.
    assert tile_cell(1e-7, 0.0, size)[1] == 0
    assert tile_cell(360 - 1e-7, 0.0, size)[1] == 360 * 3600 / size - 1
    assert tile_cell(-1e-7, 0.0, size) == tile_cell(360 - 1e-7, 0.0, size)
    with pytest.raises(InvalidArgumentError, match="tile_size"):
        tile_cell(0.0, 0.0, 0.0)
    with pytest.raises(InvalidArgumentError, match="tile_size"):
        PipelineConfig(tile_size=-1.0).validate()


def test_tiles_partition_the_tasks_in_order():
    rng = np.random.default_rng(3)
    catalogue = {"id": np.arange(400), "ra": 150 + rng.uniform(0, 0.05, 400),
                 "dec": 2 + rng.uniform(0, 0.05, 400), "size": np.full(400, np.nan)}
    catalogue["ra"][7] = np.nan
    tasks = build_tasks(catalogue, 1.0, 5)
    for size in (10.0, 60.0, None):
        tiles = build_tiles(tasks, catalogue, size)
        flat = [t.task_id for tile in tiles for t in tile]
        assert sorted(flat) == [t.task_id for t in tasks]  # each task exactly once
        assert all([t.task_id for t in tile] == sorted(t.task_id for t in tile)
                   for tile in tiles)
        assert [tile[0].task_id for tile in tiles] == sorted(tile[0].task_id for tile in tiles)
        if size is None:
            assert len(tiles) == 1
        else:  # every tile spans at most one cell
            for tile in tiles:
                cells = {tile_cell(catalogue["ra"][t.members[0]],
                                   catalogue["dec"][t.members[0]], size)
                         for t in tile if np.isfinite(catalogue["ra"][t.members[0]])}
                assert len(cells) <= 1
    # 0.05 deg = 180": 10" tiles cut the field into hundreds, 60" into about 16.
    assert len(build_tiles(tasks, catalogue, 10.0)) > 100
    assert 9 <= len(build_tiles(tasks, catalogue, 60.0)) <= 30


def test_catalogue_does_not_depend_on_the_tile_size(field, bank):
    _, exposures, psfs, catalogue = field
    tables = [measure_catalogue(exposures, psfs, catalogue, measure_config=fast(),
                                config=PipelineConfig(tile_size=size), bank=bank,
                                progress=False)
              for size in (10.0, 60.0, None)]
    assert len({len(t) for t in tables}) == 1 and len(tables[0]) == len(catalogue)
    assert_tables_identical(tables[0], tables[1])
    assert_tables_identical(tables[0], tables[2])
    # On 2 threads, tiles finish in any order: the same rows again.
    threaded = measure_catalogue(exposures, psfs, catalogue, measure_config=fast(),
                                 config=PipelineConfig(tile_size=10.0), bank=bank,
                                 progress=False, threads=2)
    assert_tables_identical(tables[0], threaded)


def test_log_file_has_one_json_line_per_tile_and_the_summary_names_workers(field, tmp_path,
                                                                           capsys):
    import json

    from astropy.table import Table

    from lensmc.cli import main
    from lensmc.pipeline.progress import summarise

    result, _, _, catalogue = field
    cat = tmp_path / "cat.fits"
    Table(catalogue).write(cat)
    log = tmp_path / "run.jsonl"
    images = [a for e in result.exposures for a in ("--image", str(e.image))]
    status = main(["measure", *images, "--psf", str(result.exposures[0].psf), "--catalog",
                   str(cat), "--fast", "--tile-size", "10", "--output",
                   str(tmp_path / "out.fits"), "--log-file", str(log), "--no-progress",
                   "--no-segmentation"])
    assert status == 0
    records = [json.loads(line) for line in log.read_text().splitlines()]
    tiles = [r for r in records if r["event"] == "tile"]
    assert sum(r["objects"] for r in tiles) == len(catalogue)
    assert len({r["tile"] for r in tiles}) == len(tiles) > 1
    assert all(r["workers"] and r["measure_seconds"] > 0 for r in tiles)
    [summary] = [r for r in records if r["event"] == "summary"]
    assert "per worker:" in summary["message"]
    # The rates: objects over measuring seconds, by worker.
    s = summarise([], 0, 1.0, "processes", 2, {"a:1": (10, 2.0), "b:2": (6, 3.0)})
    assert s.worker_rates() == {"a:1": 5.0, "b:2": 2.0}
    assert "a:1 10 obj at 5.00/s" in str(s)
