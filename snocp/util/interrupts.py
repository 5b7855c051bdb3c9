"""Ctrl-C (and SIGTERM) that stop a command cleanly and promptly.

CasADi polls Python's signal handlers while IPOPT runs; with Python's default handler a Ctrl-C
that lands in a solve becomes CasADi's ``KeyboardInterruptException`` warning and a failed solve,
and the run goes on. With :func:`install` (the ``snocp`` command does it) a signal during a solve
only sets a flag: the solve finishes (milliseconds) and :func:`solving` raises KeyboardInterrupt
right after it; anywhere else the signal raises KeyboardInterrupt at once, as Python's own would.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

_state = {"installed": False, "requested": False, "in_solver": False}


def _on_signal(signum, frame) -> None:
    if not _state["in_solver"]:
        raise KeyboardInterrupt
    _state["requested"] = True  # held until the solver returns (``solving``)


def install() -> None:
    """Route SIGINT and SIGTERM through the handler above (main thread only)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    _state["installed"] = True


def ignore_in_worker() -> None:
    """Worker processes leave Ctrl-C to their parent, which terminates the pool."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def solving() -> Iterator[None]:
    """Around a solver call: a signal meanwhile is held until the call returns."""
    outer = _state["in_solver"]
    _state["in_solver"] = True
    try:
        yield
    finally:
        _state["in_solver"] = outer
    if _state["requested"] and _state["installed"] and not outer:
        _state["requested"] = False  # raised once: a caller that catches it can go on solving
        raise KeyboardInterrupt
