"""Sky tiles: the unit of work sent to a worker.

A tile is the set of tasks whose group centres fall in one cell of a fixed grid on the
sky, so that a worker measures neighbouring groups together and reads only the part of
each exposure around them. The grid does not depend on the catalogue or the exposures:
declination bands of height `tile_size`, each cut in right ascension into the whole number
of cells nearest to `tile_size` wide at the band's centre (so the cells close exactly
around the pole axis and RA = 0/360 is a cell boundary). A cell is a (band, column) pair.

Which tile a task lands in decides only where and with which neighbours it runs, never its
rows: a group is measured from its own stamps with a random stream seeded from its own
members (:mod:`.group_measurement`), so the catalogue is the same for any tile size.
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from ..errors import InvalidArgumentError
from .group_measurement import _group_centre as group_centre
from .tasks import GroupTask

__all__ = ["tile_cell", "build_tiles"]

Cell = Tuple[int, int]


def tile_cell(ra: float, dec: float, tile_size: float) -> Cell:
    """The grid cell, (declination band, RA column), holding the sky position (degrees).

    Parameters
    ----------
    ra, dec : float
        Degrees.
    tile_size : float
        Side of a cell, arcsec (positive).
    """
    if not (np.isfinite(tile_size) and tile_size > 0):
        raise InvalidArgumentError(f"tile_size: must be positive, got {tile_size!r}")
    side = tile_size / 3600.0
    bands = max(1, int(np.ceil(180.0 / side)))
    band = min(int(np.floor((dec + 90.0) / side)), bands - 1)
    centre = -90.0 + (band + 0.5) * side
    columns = max(1, int(round(360.0 * np.cos(np.radians(min(abs(centre), 90.0))) / side)))
    column = min(int(np.floor((ra % 360.0) / 360.0 * columns)), columns - 1)
    return band, column


def build_tiles(tasks: Sequence[GroupTask], catalogue: Mapping[str, np.ndarray],
                tile_size: Optional[float]) -> List[List[GroupTask]]:
    """The tasks cut into tiles, each in task order, the tiles ordered by their first task.

    Parameters
    ----------
    tasks : sequence of GroupTask
    catalogue : dict of numpy.ndarray
        ``ra``, ``dec`` (degrees).
    tile_size : float or None
        Cell side, arcsec; None puts every task in one tile (the whole field). A group
        with a non-finite position (flagged by its task) goes to a tile of its own cell
        (-1, -1).
    """
    if tile_size is None:
        return [list(tasks)] if len(tasks) else []
    tiles: Dict[Cell, List[GroupTask]] = {}
    ra, dec = catalogue["ra"], catalogue["dec"]
    for task in tasks:
        members = list(task.members)
        r, d = ra[members], dec[members]
        if np.all(np.isfinite(r)) and np.all(np.isfinite(d)):
            cell = tile_cell(*group_centre(r, d), tile_size)
        else:
            cell = (-1, -1)
        tiles.setdefault(cell, []).append(task)
    # dicts keep insertion order: tiles come in the order of their first task.
    return list(tiles.values())
