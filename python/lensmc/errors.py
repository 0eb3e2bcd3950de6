"""The exceptions and warnings raised by lensmc.

Every error raised by the library derives from :class:`LensMCError`. Bad arguments raise
:class:`InvalidArgumentError`, which is also a :class:`ValueError`; its message names the
argument. Per-object measurement failures are never exceptions: they are flags in the output.
"""

from ._core import InvalidArgumentError, LensMCError

__all__ = ["LensMCError", "InvalidArgumentError", "PSFNormalisationWarning"]


class PSFNormalisationWarning(UserWarning):
    """A PSF image did not sum to 1 within the tolerance; it was renormalised."""
