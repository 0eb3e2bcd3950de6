"""Input files checked before use: a path that is missing, a directory or not a regular
file, and a FITS file that is truncated or corrupt, are :class:`InvalidArgumentError` naming
the file and what is wrong (astropy would otherwise fail later with errors such as
"buffer is too small for requested array", or silently drop a damaged extension).
"""

import contextlib
import mmap
import os
import stat
import warnings
from pathlib import Path
from typing import Iterator, Optional, Union

from astropy.io import fits

from ..errors import InvalidArgumentError

__all__ = ["check_input_file", "open_fits", "hdu_data"]

PathLike = Union[str, "os.PathLike[str]"]

#: Start of astropy's warning for an extension header it could not read; it then drops that
#: extension and everything after it, which is how a file cut inside a header shows.
_BAD_HEADER_WARNING = "Error validating header for HDU"


#: Leading bytes of the compressed files astropy opens transparently.
_COMPRESSED_MAGIC = (b"\x1f\x8b", b"BZh", b"PK\x03\x04")


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _label(path, what, context):
    return (f"{what}: {path}" if what else str(path)) + f": {context}"


#: The NAXIS card as it starts a header card (the key padded to 8 characters, then "= ").
_NAXIS_CARD = b"NAXIS   ="


def _check_axis_counts(path: PathLike, name: str) -> None:
    """Refuse a NAXIS card outside the standard's 0-999: astropy loops over that many axes
    when it reads the header, so a damaged NAXIS = 10**20 would hang the run."""
    if os.path.getsize(path) == 0:
        return
    with open(path, "rb") as handle, mmap.mmap(handle.fileno(), 0,
                                               access=mmap.ACCESS_READ) as content:
        at = content.find(_NAXIS_CARD)
        while at != -1:
            if at % 80 == 0:  # a card, not bytes of data that happen to match
                value = content[at + 10:at + 80].split(b"/")[0].strip()
                if not (value.isdigit() and int(value) <= 999):
                    raise InvalidArgumentError(
                        f"{name}corrupt: NAXIS = {value.decode('ascii', 'replace')!r} is "
                        f"not an axis count (0 to 999)")
            at = content.find(_NAXIS_CARD, at + 1)


def check_input_file(path: PathLike, what: Optional[str] = None, context: str = "") -> Path:
    """The path of an existing, readable regular file.

    Parameters
    ----------
    path : str or os.PathLike
    what : str, optional
        What the file is for (an option name such as ``--weight``), put before the path in
        messages.
    context : str
        Put between the path and the problem in messages, e.g. ``"cannot be read as FITS: "``.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InvalidArgumentError
        When the path does not exist, is a directory or another non-regular file (a FIFO
        would block the run), or cannot be opened for reading.
    """
    name = _label(path, what, context)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise InvalidArgumentError(f"{name}no such file") from None
    except OSError as error:  # permission on a parent, a name too long, a loop, ...
        raise InvalidArgumentError(f"{name}cannot be accessed ({error.strerror})") from None
    if stat.S_ISDIR(mode):
        raise InvalidArgumentError(f"{name}is a directory, not a file")
    if not stat.S_ISREG(mode):
        raise InvalidArgumentError(f"{name}not a regular file")
    try:
        with open(path, "rb"):
            pass
    except OSError as error:
        raise InvalidArgumentError(f"{name}cannot be opened ({error.strerror})") from None
    return Path(path)


@contextlib.contextmanager
def open_fits(path: PathLike, what: Optional[str] = None,
              context: str = "cannot be read as FITS: ") -> Iterator[fits.HDUList]:
    """Open a FITS file, every header read and checked against the file's length.

    Parameters
    ----------
    path : str or os.PathLike
    what, context : str
        Around the path in messages, as in :func:`check_input_file`.

    Yields
    ------
    astropy.io.fits.HDUList
        Opened without memory mapping; closed on exit.

    Raises
    ------
    InvalidArgumentError
        For the cases of :func:`check_input_file`, a file that is not FITS, a header that
        cannot be read, and an HDU whose data run past the end of the file (truncation).
    """
    check_input_file(path, what, context)
    name = _label(path, what, context)
    # Offsets in a compressed file (gzip, bzip2, zip) are in the uncompressed stream, so
    # its length says nothing; a cut stream fails when decompressed (hdu_data).
    with open(path, "rb") as f:
        compressed = f.read(4).startswith(_COMPRESSED_MAGIC)
    length = None if compressed else os.path.getsize(path)
    if not compressed:
        _check_axis_counts(path, name)
    # astropy leaves the file it opened from a path open when the header cannot be read;
    # a file object of our own is closed whatever happens (compressed files keep the path,
    # which astropy needs to pick the decompressor).
    handle = None if compressed else open(path, "rb")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            hdus = fits.open(path if handle is None else handle, memmap=False,
                             lazy_load_hdus=False)
    except Exception as error:  # astropy raises OSError, ValueError, VerifyError, ...
        if handle is not None:
            handle.close()
        raise InvalidArgumentError(f"{name}not a readable FITS file "
                                   f"({_one_line(error)})") from None
    try:
        for warning in caught:
            message = str(warning.message)
            if message.startswith(_BAD_HEADER_WARNING):
                # astropy's message: a first line naming the HDU, the reason, a hint.
                lines = [line.strip() for line in message.splitlines() if line.strip()]
                reason = "; ".join(lines[1:-1]) if len(lines) > 2 else _one_line(message)
                raise InvalidArgumentError(
                    f"{name}corrupt or truncated: HDU {len(hdus)} has an "
                    f"unreadable header ({reason})")
        for index, hdu in enumerate(hdus):
            end = _data_end(hdus, index, hdu)
            if end is not None and length is not None and end > length:
                raise InvalidArgumentError(
                    f"{name}truncated: HDU {index} ({hdu.name or 'PRIMARY'}) needs "
                    f"{end} bytes, the file has {length}")
        yield hdus
    finally:
        hdus.close()
        if handle is not None:
            handle.close()


def _data_end(hdus, index, hdu):
    """Byte offset where an HDU's data end, from its header (None if astropy cannot say)."""
    try:
        return int(hdus.fileinfo(index)["datLoc"]) + int(hdu.size)
    except Exception:  # an HDU type without these (compressed images in some versions)
        return None


def hdu_data(hdu, index: int, path: PathLike, what: Optional[str] = None,
             context: str = "cannot be read as FITS: "):
    """An HDU's data, or :class:`InvalidArgumentError` naming the file and HDU when they
    cannot be decoded."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return hdu.data
    except Exception as error:
        name = _label(path, what, context)
        raise InvalidArgumentError(f"{name}HDU {index} ({hdu.name or 'PRIMARY'}): data "
                                   f"cannot be read ({_one_line(error)})") from None
