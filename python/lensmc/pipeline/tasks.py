"""The units of work of a catalogue run: one task per friend-of-friend group.

A task names the catalogue rows of its members, so it is a few integers: cheap to send to
any worker. Tasks are numbered in catalogue order; the numbering, and so a run directory,
depends only on the catalogue and the grouping settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Mapping, Optional, Tuple

import numpy as np

from .catalogue import PIPELINE_FLAGS
from .grouping import footprint_groups, friends_of_friends

__all__ = ["GroupTask", "build_tasks"]


@dataclass(frozen=True)
class GroupTask:
    """One group to measure.

    Attributes
    ----------
    task_id : int
        Position in the run's task list (its key in a run directory's tile files).
    group_id : int
        Friend-of-friend group label.
    group_size : int
        Members of the whole group (more than `members` for a group measured object by
        object because it exceeded max_group_size).
    members : tuple of int
        Catalogue rows measured jointly by this task.
    flags : int
        Flags set on every row of the task (GROUP_TOO_LARGE).
    """

    task_id: int
    group_id: int
    group_size: int
    members: Tuple[int, ...]
    flags: int = 0


def build_tasks(catalogue: Mapping[str, np.ndarray], r_friend: float,
                max_group_size: int,
                footprints: Optional[np.ndarray] = None) -> List[GroupTask]:
    """The tasks of a catalogue (as :func:`~lensmc.pipeline.inputs.read_catalogue` returns).

    Groups larger than `max_group_size` become one task per member, flagged
    GROUP_TOO_LARGE: too large to sample jointly, each member is measured alone with the
    others masked by the segmentation (if any), instead of a run that does not finish.
    With `footprints` (radii in arcsec, :mod:`.footprints`), the friend-of-friend groups
    are merged further where footprints overlap, up to `max_group_size` members
    (:func:`~.grouping.footprint_groups`).
    """
    if footprints is None:
        labels = friends_of_friends(catalogue["ra"], catalogue["dec"], r_friend)
    else:
        labels = footprint_groups(catalogue["ra"], catalogue["dec"], footprints, r_friend,
                                  max_group_size)
    tasks: List[GroupTask] = []
    if not len(labels):
        return tasks
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    for members in np.split(order, bounds):
        g = int(labels[members[0]])
        if len(members) > max_group_size:
            tasks += [GroupTask(len(tasks) + k, g, len(members), (int(m),),
                                PIPELINE_FLAGS["GROUP_TOO_LARGE"])
                      for k, m in enumerate(members)]
        else:
            tasks.append(GroupTask(len(tasks), g, len(members),
                                   tuple(int(m) for m in members)))
    return tasks
