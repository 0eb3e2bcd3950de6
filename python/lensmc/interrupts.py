"""SIGINT and SIGTERM as an orderly stop: :class:`Interrupted` instead of a traceback or a
silent kill, never in the middle of a write that must be whole.

The command line installs :func:`handlers` around a command; code that writes something
which must not be torn (a run directory's tile file) runs it inside :func:`deferred`, and a
signal that arrives meanwhile is raised as soon as the block ends.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Dict, Iterator, Optional

__all__ = ["Interrupted", "handlers", "deferred"]

#: The signals stopped in order, and the exit status of each (128 + the signal number).
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal.

    Attributes
    ----------
    signum : int
        The signal.
    exit_status : int
        128 + `signum` (130 for SIGINT, 143 for SIGTERM), as a shell reports it.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.exit_status = 128 + self.signum


_state: Dict[str, Any] = {"depth": 0, "pending": None}


def _handle(signum: int, frame: Any) -> None:
    if _state["depth"]:
        _state["pending"] = signum
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold a SIGINT/SIGTERM that arrives inside the block until it ends, then raise it."""
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
        pending: Optional[int] = _state["pending"]
        if _state["depth"] == 0 and pending is not None:
            _state["pending"] = None
            raise Interrupted(pending)


@contextlib.contextmanager
def handlers() -> Iterator[None]:
    """Raise :class:`Interrupted` on SIGINT and SIGTERM inside the block (in the main
    thread only; elsewhere the block runs with the handlers it had)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handle) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _state["pending"] = None
