"""Output files that are never half-written and never clobber what the user did not give up.

:func:`atomic_output` hands out a temporary name in the target's own directory; the file
written there is flushed to disk (``fsync``) and renamed over the target only when the
writer returned, so a reader sees the old file or the whole new one, never a torn one, and
a failed write (a full disk, a file-size limit, a vanished directory) leaves nothing behind.
:func:`check_output_path` refuses, before any work, a target that is one of the run's inputs
(symlinks resolved), that cannot be created, or that exists and may not be replaced.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, List, Optional, Tuple, Union

from .errors import InvalidArgumentError

__all__ = ["OutputWriteError", "atomic_output", "check_output_path", "same_file",
           "optional_paths"]

PathLike = Union[str, "os.PathLike[str]"]


class OutputWriteError(OSError):
    """Writing an output file failed; the target was left as it was (no partial file)."""


def _fsync_path(path: str, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        descriptor = os.open(path, flags)
    except OSError:
        if directory:  # some file systems cannot open a directory; the rename still holds
            return
        raise
    try:
        os.fsync(descriptor)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(descriptor)


@contextlib.contextmanager
def atomic_output(path: PathLike) -> Iterator[str]:
    """A temporary path next to `path` to write to; renamed onto `path` on success.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)place.

    Yields
    ------
    str
        Where to write the file (in the same directory, so the rename is atomic).

    Raises
    ------
    OutputWriteError
        When the temporary file cannot be created, written, synced or renamed; the
        temporary file is removed and `path` is untouched. The message names `path` and
        the cause.
    """
    target = os.path.abspath(os.fspath(path))
    directory, name = os.path.split(target)
    try:
        descriptor, temporary = tempfile.mkstemp(prefix=f".{name}.", suffix=".part",
                                                 dir=directory)
        os.close(descriptor)
    except OSError as error:
        raise OutputWriteError(error.errno, f"cannot write {target}: "
                               f"{error.strerror or error}") from None
    try:
        try:
            yield temporary
            _fsync_path(temporary)
            os.replace(temporary, target)
        except OSError as error:
            raise OutputWriteError(error.errno, f"cannot write {target}: "
                                   f"{error.strerror or error}") from error
        _fsync_path(directory, directory=True)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether two paths name the same file (symlinks resolved; hard links too when both
    exist)."""
    try:
        if os.path.exists(a) and os.path.exists(b) and os.path.samefile(a, b):
            return True
    except OSError:
        pass
    return Path(a).resolve() == Path(b).resolve()


def check_output_path(path: PathLike, option: str,
                      inputs: Iterable[Tuple[str, Optional[PathLike]]] = (),
                      overwrite: bool = False) -> Path:
    """Check, before any work, that `path` can be written as an output.

    Parameters
    ----------
    path : str or os.PathLike
    option : str
        The option or argument that gave `path`, named in messages (``--output``).
    inputs : iterable of (option, path)
        The run's input files (and other outputs): `path` may be none of them.
    overwrite : bool
        Whether an existing file at `path` may be replaced.

    Returns
    -------
    pathlib.Path
        The absolute path.

    Raises
    ------
    InvalidArgumentError
        When `path` is one of `inputs`, is a directory, exists without `overwrite`, or its
        directory is missing or does not let a file be created there.
    """
    target = Path(os.path.abspath(os.fspath(path)))
    for other_option, other in inputs:
        if other is not None and same_file(target, other):
            raise InvalidArgumentError(f"{option}: {path} is also the {other_option} file; "
                                       f"choose another output path")
    if target.is_dir():
        raise InvalidArgumentError(f"{option}: {path} is a directory")
    parent = target.parent
    if not parent.is_dir():
        raise InvalidArgumentError(f"{option}: directory {parent} does not exist")
    if target.exists() or target.is_symlink():
        if not overwrite:
            raise InvalidArgumentError(f"{option}: {path} exists; give --overwrite to replace "
                                       f"it")
        if not os.access(target, os.W_OK) and not os.access(parent, os.W_OK):
            raise InvalidArgumentError(f"{option}: {path} exists and cannot be replaced")
    _probe_directory(parent, option)
    return target


def _probe_directory(directory: Path, option: str) -> None:
    """Create and remove a file in `directory`: the only test that holds for every file
    system and user (``os.access`` says yes to root on a read-only or virtual one)."""
    try:
        descriptor, probe = tempfile.mkstemp(prefix=".lensmc-probe.", dir=directory)
    except OSError as error:
        raise InvalidArgumentError(f"{option}: cannot create files in {directory} "
                                   f"({error.strerror or error})") from None
    os.close(descriptor)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def optional_paths(option: str, paths: Optional[Iterable[Optional[PathLike]]]
                   ) -> List[Tuple[str, PathLike]]:
    """``(option, path)`` pairs of the given paths (None and missing lists skipped)."""
    return [(option, p) for p in (paths or []) if p is not None]
