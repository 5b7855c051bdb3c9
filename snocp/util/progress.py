"""Progress for long work (collection, training, evaluation): a tqdm bar on a terminal; in a log
(stderr not a terminal) one plain line now and then instead of a redraw per item."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm

LOG_INTERVAL_S = 15.0  # seconds between lines in a log


class _LogLines:
    """The part of tqdm's interface snocp uses, printing ``desc: n/total unit (pct), elapsed`` lines."""

    def __init__(self, iterable=None, total=None, desc="", unit="it", file=None, interval=LOG_INTERVAL_S):
        self.iterable, self.desc, self.unit = iterable, desc, unit
        self.total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        self.file = file or sys.stderr
        self.n, self.interval, self.postfix = 0, interval, ""
        self.t0 = self.last = time.monotonic()

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update(1)

    def _line(self) -> None:
        pct = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
        of = f"/{self.total}" if self.total is not None else ""
        post = f", {self.postfix}" if self.postfix else ""
        print(
            f"{self.desc}: {self.n}{of} {self.unit}{pct}, {time.monotonic() - self.t0:.0f} s{post}",
            file=self.file,
            flush=True,
        )

    def update(self, k: int = 1) -> None:
        self.n += k
        now = time.monotonic()
        if now - self.last >= self.interval:
            self.last = now
            self._line()

    def set_postfix(self, **kwargs) -> None:
        self.postfix = ", ".join(f"{k}={v}" for k, v in kwargs.items())

    def close(self) -> None:
        if self.n:
            self._line()


def bar(iterable=None, *, total=None, desc: str, unit: str, enabled: bool = True):
    """A progress bar over ``iterable`` (or ``total`` items updated by hand); nothing if not ``enabled``."""
    if not enabled:
        return tqdm(iterable, total=total, disable=True)
    if sys.stderr.isatty():
        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False, file=sys.stderr)
    return _LogLines(iterable, total, desc, unit)
