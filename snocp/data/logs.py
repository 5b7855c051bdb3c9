"""Learning from logged data: read a user's file of trajectories recorded on a real system.

snocp's own data come from random-control rollouts of a simulator (``snocp.data.collect.collect``); a
system without a simulator has only a log. ``load_log`` turns such a log (``.npz`` or ``.csv``,
per step a state ``x`` and a control ``u``, a trajectory id, the time step and optionally
``xdot``) into the same :class:`snocp.data.collect.Dataset`, with ``xdot`` formed exactly as the
collection forms it: ``(x[k+1] - x[k]) / dt`` within a trajectory, ``u[k]`` being the control
applied between ``x[k]`` and ``x[k+1]`` (so the last step of each trajectory, which has no
successor, is dropped). See ``docs/own-system.md`` for the file format.

A log is user input, so every problem is a :class:`snocp.problem.ConfigError` whose message is
one line naming the file and the array or the CSV row (1-based line number, header = line 1) at
fault, e.g. ``data/log.csv: row 17: x1: expected a finite number, got 'nan'``. The last row of
each trajectory may hold no control (NaN, or empty CSV cells): it is dropped anyway.
``file_hash`` is the content hash that caches what is learned from the file. Each format has
its reader (``snocp.data.log_npz``, ``snocp.data.log_csv``); ``snocp.data.log_common`` makes
the dataset of what they read.

This module imports no torch: validating a log must be quick.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from snocp.data.dataset import Dataset
from snocp.data.log_common import NO_CONTROL, _assemble
from snocp.data.log_csv import TRAJ_COLUMNS, _read_csv
from snocp.data.log_npz import _read_npz
from snocp.util.errors import ConfigError

__all__ = ["DT_RTOL", "HASH_CHARS", "NO_CONTROL", "SUFFIXES", "TRAJ_COLUMNS", "file_hash", "load_log"]

SUFFIXES = (".npz", ".csv")
# Relative tolerance within which time steps count as equal (a t column's steps within a
# trajectory; the file's steps against the caller's dt).
DT_RTOL = 1e-6
HASH_CHARS = 12  # hex characters of sha256 kept: the cache key


def file_hash(path: str | os.PathLike) -> str:
    """sha256 of the file's bytes, its first ``HASH_CHARS`` hex characters (the cache key)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:HASH_CHARS]


def load_log(
    path: str | os.PathLike,
    dt: float | None = None,
    nx: int | None = None,
    nu: int | None = None,
    state_columns: Sequence[str] | None = None,
    control_columns: Sequence[str] | None = None,
    *,
    dt_rtol: float = DT_RTOL,
) -> Dataset:
    """Read a logged-trajectory file (``.npz`` or ``.csv``) into a :class:`Dataset`.

    ``dt`` is the time step when the file gives none (a file that does give one must agree with
    it within ``dt_rtol``); ``nx`` / ``nu``, when given, are the state and control dimensions the
    file must have; ``state_columns`` / ``control_columns`` name a CSV file's state and control
    columns in order (default ``x0, x1, ...`` and ``u0, u1, ...``). Raises :class:`ConfigError`.
    """
    name = str(path)
    path = Path(path)
    _check_args(name, dt, nx, nu, state_columns, control_columns, dt_rtol)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ConfigError(
            f"{name}: unknown file type {path.suffix or '(no extension)'!r}: expected one of {', '.join(SUFFIXES)}"
        )
    try:
        # Parse the very bytes that are hashed, so the cache key always describes what was read.
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read the file: {exc.strerror or exc}") from None
    if not raw:
        raise ConfigError(f"{name}: empty file")
    if suffix == ".npz":
        if state_columns is not None or control_columns is not None:
            which = "state_columns" if state_columns is not None else "control_columns"
            raise ConfigError(
                f"{name}: {which}: only a CSV file has named columns (an .npz file's x and u columns are positional)"
            )
        fields, at = _read_npz(name, raw, nx, nu)
    else:
        fields, at = _read_csv(name, raw, nx, nu, state_columns, control_columns)
    dataset = _assemble(name, fields, at, dt, dt_rtol)
    dataset.meta.update(source=name, source_hash=hashlib.sha256(raw).hexdigest()[:HASH_CHARS])
    # Put the documented keys first, in the documented order.
    order = ("source", "source_hash", "dt", "samples", "trajectories", "mean_length")
    dataset.meta = {**{k: dataset.meta[k] for k in order}, **dataset.meta}
    return dataset


# ----------------------------------------------------------------------------- arguments
def _check_args(name: str, dt, nx, nu, state_columns, control_columns, dt_rtol) -> None:
    """The caller's arguments, checked before the file is read."""
    if dt is not None and not (_is_real(dt) and np.isfinite(dt) and dt > 0):
        raise ConfigError(f"{name}: dt: expected a positive finite time step, got {dt!r}")
    for label, n in (("nx", nx), ("nu", nu)):
        if n is not None and not (isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n > 0):
            raise ConfigError(f"{name}: {label}: expected a positive integer, got {n!r}")
    for label, cols, n, n_label in (
        ("state_columns", state_columns, nx, "nx"),
        ("control_columns", control_columns, nu, "nu"),
    ):
        if cols is None:
            continue
        if isinstance(cols, str) or not all(isinstance(c, str) and c.strip() for c in cols) or not cols:
            raise ConfigError(f"{name}: {label}: expected a non-empty list of column names, got {cols!r}")
        stripped = [c.strip() for c in cols]
        if len(set(stripped)) != len(stripped):
            raise ConfigError(f"{name}: {label}: a column is named twice in {list(cols)!r}")
        if n is not None and len(stripped) != n:
            raise ConfigError(f"{name}: {label}: {len(stripped)} names given but {n_label}={n}")
    if state_columns is not None and control_columns is not None:
        both = sorted({c.strip() for c in state_columns} & {c.strip() for c in control_columns})
        if both:
            raise ConfigError(f"{name}: column {both[0]!r} is named both a state and a control column")
    if not (_is_real(dt_rtol) and np.isfinite(dt_rtol) and dt_rtol >= 0):
        raise ConfigError(f"{name}: dt_rtol: expected a non-negative finite number, got {dt_rtol!r}")


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
