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
``file_hash`` is the content hash that caches what is learned from the file.

This module imports no torch: validating a log must be quick.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import re
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from snocp.data.dataset import Dataset
from snocp.util.errors import ConfigError

SUFFIXES = (".npz", ".csv")
TRAJ_COLUMNS = ("traj", "trajectory", "episode")  # accepted names of the trajectory-id column
# Relative tolerance within which time steps count as equal (a t column's steps within a
# trajectory; the file's steps against the caller's dt).
DT_RTOL = 1e-6
HASH_CHARS = 12  # hex characters of sha256 kept: the cache key
# The last row of each trajectory has no successor, so no step follows its control: it may hold
# none (NaN, or an empty CSV cell). Any other row needs one.
NO_CONTROL = "only the last row of each trajectory may hold no control"

# Locates sample i of a field in messages: "f.npz: x: index 3" or "f.csv: row 5: x0".
_At = Callable[[int, str], str]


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


# ----------------------------------------------------------------------------- npz
def _read_npz(name: str, raw: bytes, nx: int | None, nu: int | None) -> tuple[dict, _At]:
    try:
        z = np.load(io.BytesIO(raw), allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{name}: not a readable .npz file ({_one_line(exc)})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ConfigError(f"{name}: not an .npz archive (a single .npy array?): save the arrays with numpy.savez")
    with z:
        arrays = {}
        for key in ("x", "u", "xdot", "traj", "dt", "t"):
            if key in z.files:
                try:
                    arrays[key] = z[key]
                except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                    raise ConfigError(f"{name}: {key}: cannot read the array ({_one_line(exc)})") from None
        found = ", ".join(z.files) or "none"

    def at(i: int, field: str) -> str:
        return f"{name}: {field}: index {i}"

    for key in ("x", "u"):
        if key not in arrays:
            raise ConfigError(f"{name}: {key}: missing array (arrays in the file: {found})")
    for key, a in arrays.items():
        if key != "traj" and a.dtype.kind not in "biuf":
            raise ConfigError(f"{name}: {key}: expected a numeric array, got dtype {a.dtype}")
    x = arrays["x"]
    if x.ndim != 2 or (nx is not None and x.shape[1] != nx):
        raise ConfigError(f"{name}: x: expected a (S, {nx if nx is not None else 'N'}) array, got shape {x.shape}")
    S, N = x.shape
    if S == 0:
        raise ConfigError(f"{name}: x: no steps (shape {x.shape})")
    u = arrays["u"]
    if u.ndim != 2 or u.shape[0] != S or (nu is not None and u.shape[1] != nu):
        raise ConfigError(
            f"{name}: u: expected a ({S}, {nu if nu is not None else 'M'}) array (a row per step "
            f"of x), got shape {u.shape}"
        )
    x = _finite_npz(name, "x", x)
    u = u.astype(np.float64)
    last = None
    if np.isnan(u).any():  # the last row of each trajectory may hold no control
        last = _last_rows(_traj_npz(name, arrays["traj"], S) if "traj" in arrays else [0] * S)
    fields = {
        "x": x,
        "u": _finite_npz(name, "u", u, last),
        "names": {"traj": "traj"},
        "kind": "array",
        "state_columns": [f"x{i}" for i in range(N)],
        "control_columns": [f"u{j}" for j in range(u.shape[1])],
    }
    if "xdot" in arrays:
        if arrays["xdot"].shape != x.shape:
            raise ConfigError(f"{name}: xdot: expected a ({S}, {N}) array like x, got shape {arrays['xdot'].shape}")
        fields["xdot"] = _finite_npz(name, "xdot", arrays["xdot"])
    if "traj" in arrays:
        fields["traj"] = _traj_npz(name, arrays["traj"], S)
    if "dt" in arrays and "t" in arrays:
        raise ConfigError(f"{name}: dt: the file has both 'dt' and 't'; keep one")
    if "dt" in arrays:
        d = arrays["dt"]
        if d.shape in ((), (1,)):
            d = np.full(S, float(d.reshape(-1)[0]))
            fields["dt_scalar"] = True  # messages then name the array, not an index
        elif d.shape != (S,):
            raise ConfigError(f"{name}: dt: expected a scalar or a ({S},) array, got shape {d.shape}")
        fields["dt"] = d.astype(np.float64)
        fields["names"]["dt"] = "dt"
    if "t" in arrays:
        if arrays["t"].shape != (S,):
            raise ConfigError(f"{name}: t: expected a ({S},) array, got shape {arrays['t'].shape}")
        fields["t"] = _finite_npz(name, "t", arrays["t"])
        fields["names"]["t"] = "t"
    return fields, at


def _finite_npz(name: str, key: str, a: np.ndarray, no_control: np.ndarray | None = None) -> np.ndarray:
    """``a`` as float64, every entry finite; ``no_control`` (a flag per row): rows that may hold
    NaN (a trajectory's last row, which holds no control)."""
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if no_control is not None:
        bad &= ~(np.isnan(a) & no_control[:, None])
    bad = np.argwhere(bad)
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        shown = idx[0] if len(idx) == 1 else idx
        hint = f" ({NO_CONTROL})" if no_control is not None and np.isnan(a[idx]) else ""
        raise ConfigError(f"{name}: {key}: expected finite values, got {a[idx]} at index {shown}{hint}")
    return a


def _last_rows(ids: Sequence) -> np.ndarray:
    """A flag per row: the row ends its trajectory (a run of equal ids)."""
    ids = list(ids)
    return np.array([i == len(ids) - 1 or ids[i] != ids[i + 1] for i in range(len(ids))], dtype=bool)


def _traj_npz(name: str, a: np.ndarray, S: int) -> list:
    if a.shape != (S,):
        raise ConfigError(f"{name}: traj: expected a ({S},) array (an id per step), got shape {a.shape}")
    if a.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(a) | (a != np.round(a)))
        if bad.size:
            raise ConfigError(f"{name}: traj: index {bad[0]}: expected an integer trajectory id, got {a[bad[0]]}")
        a = a.astype(np.int64)
    elif a.dtype.kind not in "iuUS":
        raise ConfigError(f"{name}: traj: expected integer or string trajectory ids, got dtype {a.dtype}")
    return a.tolist()


# ----------------------------------------------------------------------------- csv
def _read_csv(
    name: str,
    raw: bytes,
    nx: int | None,
    nu: int | None,
    state_columns: Sequence[str] | None,
    control_columns: Sequence[str] | None,
) -> tuple[dict, _At]:
    try:
        text = raw.decode("utf-8-sig")  # -sig: spreadsheets often write a byte-order mark
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{name}: not a UTF-8 text file (undecodable byte at offset {exc.start})") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    header, rows, lines = None, [], []
    try:
        for row in reader:
            if not any(cell.strip() for cell in row):  # blank lines (e.g. a trailing one) carry nothing
                continue
            if header is None:
                header = [cell.strip() for cell in row]
                header_line = reader.line_num
                continue
            if len(row) != len(header):
                raise ConfigError(
                    f"{name}: row {reader.line_num}: expected {len(header)} fields as in the header, got {len(row)}"
                )
            rows.append(row)
            lines.append(reader.line_num)
    except csv.Error as exc:
        raise ConfigError(f"{name}: row {reader.line_num}: not valid CSV ({exc})") from None
    if header is None:
        raise ConfigError(f"{name}: empty file (no header)")
    if not rows:
        raise ConfigError(f"{name}: no data rows after the header (row {header_line})")
    where = f"{name}: row {header_line} (header)"
    index = {}
    for j, col in enumerate(header):
        if col in index:
            raise ConfigError(f"{where}: column {col!r} appears twice")
        index[col] = j
    listing = ", ".join(header)

    def pick(explicit, prefix, n, n_label, kind):
        if explicit is not None:
            cols = [c.strip() for c in explicit]
            for c in cols:
                if c not in index:
                    raise ConfigError(f"{where}: missing {kind} column {c!r} (columns: {listing})")
            return cols
        numbered = sorted((int(m.group(1)), c) for c in header if (m := re.fullmatch(prefix + r"(\d+)", c)))
        if not numbered:
            raise ConfigError(
                f"{where}: no {kind} columns: expected {prefix}0, {prefix}1, ... or pass "
                f"{kind}_columns= (columns: {listing})"
            )
        count = n if n is not None else len(numbered)
        want = [f"{prefix}{i}" for i in range(count)]
        missing = [c for c in want if c not in index]
        if missing:
            raise ConfigError(f"{where}: missing {kind} column {missing[0]!r} (expected {want[0]}..{want[-1]})")
        extra = [c for _, c in numbered if c not in want]
        if extra:
            hint = f" but {n_label}={n}" if n is not None else f"; expected {want[0]}..{want[-1]}"
            raise ConfigError(f"{where}: unexpected {kind} column {extra[0]!r}{hint}")
        return want

    states = pick(state_columns, "x", nx, "nx", "state")
    controls = pick(control_columns, "u", nu, "nu", "control")
    both = sorted(set(states) & set(controls))
    if both:
        raise ConfigError(f"{where}: column {both[0]!r} is both a state and a control column")
    xdots = sorted(c for c in header if re.fullmatch(r"xdot\d+", c))
    if xdots:
        want = [f"xdot{i}" for i in range(len(states))]
        if sorted(xdots) != sorted(want):
            odd = next((c for c in want if c not in index), None)
            msg = f"missing column {odd!r}" if odd else f"unexpected column {sorted(set(xdots) - set(want))[0]!r}"
            raise ConfigError(f"{where}: {msg}: xdot columns must be xdot0..xdot{len(states) - 1}, one per state")
        xdots = want
    trajs = [c for c in TRAJ_COLUMNS if c in index]
    if len(trajs) > 1:
        raise ConfigError(f"{where}: columns {trajs[0]!r} and {trajs[1]!r} both name the trajectory; keep one")
    if "t" in index and "dt" in index:
        raise ConfigError(f"{where}: columns 't' and 'dt' both give the time; keep one")

    def at(i: int, field: str) -> str:
        return f"{name}: row {lines[i]}: {field}"

    # All numeric columns in one pass, in header order, so that the first bad cell is the one reported.
    times = [c for c in ("t", "dt") if c in index]
    numeric = sorted(set(states) | set(controls) | set(xdots) | set(times), key=index.get)
    last = _last_rows([row[index[trajs[0]]].strip() for row in rows] if trajs else [0] * len(rows))
    values = _numbers(rows, index, numeric, at, set(controls), last)
    col = {c: values[:, k] for k, c in enumerate(numeric)}
    used = set(numeric) | set(trajs)
    fields = {
        "x": np.stack([col[c] for c in states], axis=1),
        "u": np.stack([col[c] for c in controls], axis=1),
        "names": {c: c for c in times},
        "kind": "column",
        "state_columns": states,
        "control_columns": controls,
        "ignored_columns": [c for c in header if c not in used],
    }
    if xdots:
        fields["xdot"] = np.stack([col[c] for c in xdots], axis=1)
    for c in times:
        fields[c] = col[c]
    if trajs:
        j = index[trajs[0]]
        ids = [row[j].strip() for row in rows]
        for i, v in enumerate(ids):
            if not v:
                raise ConfigError(f"{at(i, trajs[0])}: expected a trajectory id, got ''")
        fields["traj"] = ids
        fields["names"]["traj"] = trajs[0]
    return fields, at


def _numbers(
    rows: list, index: dict, cols: list, at: _At, controls: set = frozenset(), last: np.ndarray | None = None
) -> np.ndarray:
    """The columns ``cols`` as an (S, len(cols)) float array; the first bad cell (by row) is the
    error. A cell of a ``controls`` column on a ``last`` row (a trajectory's last) may be empty
    or NaN: NaN, no control."""
    js = [index[c] for c in cols]
    may_lack = np.zeros((len(rows), len(cols)), dtype=bool)
    if last is not None:
        may_lack[:, [k for k, c in enumerate(cols) if c in controls]] = last[:, None]

    def bad_cell(i: int, k: int, text: str, what: str) -> ConfigError:
        hint = f" ({NO_CONTROL})" if cols[k] in controls and (not text or text.lower() == "nan") else ""
        return ConfigError(f"{at(i, cols[k])}: expected {what}, got {text!r}{hint}")

    try:
        a = np.array([[float(row[j]) for j in js] for row in rows], dtype=np.float64).reshape(len(rows), len(js))
    except ValueError:
        a = np.empty((len(rows), len(js)))
        for i, row in enumerate(rows):  # rare: walk the cells to name the first bad one
            for k, j in enumerate(js):
                text = row[j].strip()
                if not text and may_lack[i, k]:
                    a[i, k] = np.nan
                    continue
                try:
                    a[i, k] = float(text)
                except ValueError:
                    raise bad_cell(i, k, text, "a number") from None
                if not (np.isfinite(a[i, k]) or (np.isnan(a[i, k]) and may_lack[i, k])):
                    raise bad_cell(i, k, text, "a finite number") from None
    bad = np.argwhere(~np.isfinite(a) & ~(np.isnan(a) & may_lack))
    if bad.size:
        i, k = (int(v) for v in bad[0])
        raise bad_cell(i, k, rows[i][js[k]].strip(), "a finite number")
    return a


# ----------------------------------------------------------------------------- common
def _assemble(name: str, f: dict, at: _At, caller_dt: float | None, rtol: float) -> Dataset:
    x, u = f["x"], f["u"]
    S = x.shape[0]
    names = f["names"]
    traj_name = names.get("traj", "traj")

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
    bounds = list(zip(starts, starts[1:] + [S]))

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
        t = f["t"]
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
    known = np.isfinite(step_dt)
    if caller_dt is not None:
        off = np.flatnonzero(known & (np.abs(step_dt - caller_dt) > rtol * caller_dt))
        if off.size:
            i = int(off[0])
            raise ConfigError(
                f"{dt_at(i)}: the file's time step {step_dt[i]:.9g} contradicts dt={caller_dt:g} given by the caller"
            )
        step_dt = np.full(S, float(caller_dt))
    elif not known.any():
        if "t" in f:
            raise ConfigError(
                f"{name}: {names['t']}: no time step: every trajectory has a single row, so t gives no step; pass dt"
            )
        raise ConfigError(f"{name}: dt: no time step: the file has no 'dt' or 't' {f['kind']} and no dt was given")

    if "xdot" in f:
        keep = ~np.isnan(u).any(axis=1)  # a trajectory's last row may hold no control: no sample
        if not keep.any():
            raise ConfigError(f"{name}: u: no row holds a control ({NO_CONTROL})")
        xdot = f["xdot"][keep]
        xdot_source = "file"
    else:
        # As snocp.data.collect.collect: xdot[k] = (x[k+1] - x[k]) / dt with u[k] applied in between, so the
        # last step of each trajectory (no successor) is dropped.
        for a, b in bounds:
            if b - a < 2:
                what = f"{at(a, traj_name)}: trajectory {ids[a]!r} has" if "traj" in f else f"{name}: the log has"
                raise ConfigError(f"{what} 1 step; forming xdot needs at least 2 (or give xdot in the file)")
        keep = np.ones(S, dtype=bool)
        keep[[b - 1 for _, b in bounds]] = False
        nxt = np.flatnonzero(keep) + 1
        xdot = (x[nxt] - x[keep]) / step_dt[keep][:, None]
        xdot_source = "finite_difference"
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
    return Dataset(x[keep], u[keep], np.asarray(xdot, dtype=np.float64), traj.astype(np.int64), meta)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
