"""What both log formats share (``snocp.data.logs``): the fields read from a file (``log_npz``,
``log_csv``) become a :class:`Dataset` here, trajectories cut and time steps checked, ``xdot``
given or formed by finite differences."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from snocp.data.dataset import Dataset
from snocp.util.errors import ConfigError

# The last row of each trajectory has no successor, so no step follows its control: it may hold
# none (NaN, or an empty CSV cell). Any other row needs one.
NO_CONTROL = "only the last row of each trajectory may hold no control"

# Locates sample i of a field in messages: "f.npz: x: index 3" or "f.csv: row 5: x0".
_At = Callable[[int, str], str]


def _last_rows(ids: Sequence) -> np.ndarray:
    """A flag per row: the row ends its trajectory (a run of equal ids)."""
    ids = list(ids)
    return np.array([i == len(ids) - 1 or ids[i] != ids[i + 1] for i in range(len(ids))], dtype=bool)


def _one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type's name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _trajectory_bounds(f: dict, at: _At) -> tuple[list, list]:
    """The trajectory ids and each trajectory's (start, end) rows: runs of equal ids."""
    S = f["x"].shape[0]
    traj_name = f["names"].get("traj", "traj")
    # Trajectories: runs of equal ids; an id that comes back after another id is an error.
    ids = f.get("traj", [0] * S)
    starts, seen = [0], {ids[0]}
    for i in range(1, S):
        if ids[i] != ids[i - 1]:
            if ids[i] in seen:
                raise ConfigError(
                    f"{at(i, traj_name)}: trajectory {ids[i]!r} resumes after another trajectory "
                    "(the steps of a trajectory must be contiguous)"
                )
            seen.add(ids[i])
            starts.append(i)
    return ids, list(zip(starts, starts[1:] + [S]))


def _t_steps(f: dict, at: _At, bounds: list, rtol: float, step_dt: np.ndarray, src: np.ndarray) -> None:
    """Fill ``step_dt`` from a t column, evenly spaced within each trajectory; ``src``: the row naming each step."""
    t, names = f["t"], f["names"]
    for a, b in bounds:
        if b - a < 2:
            continue
        d = np.diff(t[a:b])
        bad = np.flatnonzero(d <= 0)
        if bad.size:
            k = a + int(bad[0]) + 1
            raise ConfigError(
                f"{at(k, names['t'])}: time must increase within a trajectory, got {t[k]} after {t[k - 1]}"
            )
        bad = np.flatnonzero(np.abs(d - d[0]) > rtol * d[0])
        if bad.size:
            k = a + int(bad[0]) + 1
            raise ConfigError(
                f"{at(k, names['t'])}: time step {d[bad[0]]:.9g} differs from the trajectory's "
                f"first step {d[0]:.9g} (relative tolerance {rtol:g}); the log must be evenly "
                "sampled (a dropped row?)"
            )
        step_dt[a : b - 1] = d
        step_dt[b - 1] = d[0]  # constant within the trajectory, so the last row's step is known too
        src[a : b - 1] += 1  # step k of a t column is named by the row that ends it


def _file_steps(name: str, f: dict, at: _At, bounds: list, rtol: float) -> tuple[np.ndarray, _At]:
    """The file's time step of every row (NaN where it says none) and where to name step i's fault."""
    S, names = f["x"].shape[0], f["names"]
    # Per-step time step from the file; NaN where the file does not say (a one-step trajectory's t).
    step_dt = np.full(S, np.nan)
    src = np.arange(S)  # the index to name when step i's dt is at fault

    def dt_at(i: int) -> str:
        if "dt" in f:
            return f"{name}: {names['dt']}" if f.get("dt_scalar") else at(i, names["dt"])
        return at(int(src[i]), names["t"])

    if "dt" in f:
        d = f["dt"]
        bad = np.flatnonzero(~(np.isfinite(d) & (d > 0)))
        if bad.size:
            raise ConfigError(f"{dt_at(int(bad[0]))}: expected a positive finite time step, got {d[bad[0]]}")
        step_dt = d
    elif "t" in f:
        _t_steps(f, at, bounds, rtol, step_dt, src)
    return step_dt, dt_at


def _row_steps(name: str, f: dict, at: _At, bounds: list, caller_dt: float | None, rtol: float) -> np.ndarray:
    """The time step of every row: the caller's ``dt`` (the file's must agree), else the file's."""
    step_dt, dt_at = _file_steps(name, f, at, bounds, rtol)
    known = np.isfinite(step_dt)
    if caller_dt is not None:
        off = np.flatnonzero(known & (np.abs(step_dt - caller_dt) > rtol * caller_dt))
        if off.size:
            i = int(off[0])
            raise ConfigError(
                f"{dt_at(i)}: the file's time step {step_dt[i]:.9g} contradicts dt={caller_dt:g} given by the caller"
            )
        step_dt = np.full(f["x"].shape[0], float(caller_dt))
    elif not known.any():
        if "t" in f:
            raise ConfigError(
                f"{name}: {f['names']['t']}: no time step: every trajectory has a single row, so t gives no step; "
                "pass dt"
            )
        raise ConfigError(f"{name}: dt: no time step: the file has no 'dt' or 't' {f['kind']} and no dt was given")
    return step_dt


def _xdot(name: str, f: dict, at: _At, ids: list, bounds: list, step_dt: np.ndarray) -> tuple:
    """The rows kept as samples, their xdot and its source ("file" or "finite_difference")."""
    x, u = f["x"], f["u"]
    if "xdot" in f:
        keep = ~np.isnan(u).any(axis=1)  # a trajectory's last row may hold no control: no sample
        if not keep.any():
            raise ConfigError(f"{name}: u: no row holds a control ({NO_CONTROL})")
        return keep, f["xdot"][keep], "file"
    # As snocp.data.collect.collect: xdot[k] = (x[k+1] - x[k]) / dt with u[k] applied in between, so the
    # last step of each trajectory (no successor) is dropped.
    traj_name = f["names"].get("traj", "traj")
    for a, b in bounds:
        if b - a < 2:
            what = f"{at(a, traj_name)}: trajectory {ids[a]!r} has" if "traj" in f else f"{name}: the log has"
            raise ConfigError(f"{what} 1 step; forming xdot needs at least 2 (or give xdot in the file)")
    keep = np.ones(x.shape[0], dtype=bool)
    keep[[b - 1 for _, b in bounds]] = False
    nxt = np.flatnonzero(keep) + 1
    return keep, (x[nxt] - x[keep]) / step_dt[keep][:, None], "finite_difference"


def _assemble(name: str, f: dict, at: _At, caller_dt: float | None, rtol: float) -> Dataset:
    """The :class:`Dataset` of a file's fields (as ``_read_npz`` or ``_read_csv`` return them)."""
    ids, bounds = _trajectory_bounds(f, at)
    step_dt = _row_steps(name, f, at, bounds, caller_dt, rtol)
    keep, xdot, xdot_source = _xdot(name, f, at, ids, bounds, step_dt)
    traj = np.repeat(np.arange(len(bounds)), [b - a for a, b in bounds])[keep]
    dts = step_dt[keep]
    dts = dts[np.isfinite(dts)]  # not empty: some step is known (checked above) and kept
    samples = int(keep.sum())
    meta = {
        "dt": float(caller_dt) if caller_dt is not None else float(np.median(dts)),
        "samples": samples,
        "trajectories": len(bounds),
        "mean_length": samples / len(bounds),
        "dt_min": float(dts.min()),
        "dt_max": float(dts.max()),
        "xdot": xdot_source,
        "state_columns": f["state_columns"],
        "control_columns": f["control_columns"],
    }
    if f.get("ignored_columns"):
        meta["ignored_columns"] = f["ignored_columns"]
    return Dataset(f["x"][keep], f["u"][keep], np.asarray(xdot, dtype=np.float64), traj.astype(np.int64), meta)
