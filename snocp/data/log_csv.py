"""The ``.csv`` log format (``snocp.data.logs``): a header row naming the columns (``x0, x1, ...``,
``u0, ...``, optionally ``xdot0, ...``, a trajectory id, ``t`` or ``dt``), one row per step, read
into the fields ``snocp.data.log_common._assemble`` takes."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from snocp.data.log_common import NO_CONTROL, _At, _last_rows
from snocp.util.errors import ConfigError

TRAJ_COLUMNS = ("traj", "trajectory", "episode")  # accepted names of the trajectory-id column


@dataclass
class _Header:
    """A CSV log's header: its column names, each one's position, and how messages name it."""

    columns: list  # the names, stripped, in order
    line: int  # its line number
    where: str  # "f.csv: row 1 (header)"
    index: dict  # name -> position

    @property
    def listing(self) -> str:
        """The column names, comma-separated (for messages)."""
        return ", ".join(self.columns)


def _csv_rows(name: str, raw: bytes) -> tuple[_Header, list, list]:
    """The header, the data rows (blank ones skipped) and each row's line number of a CSV log's bytes."""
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
    head = _Header(header, header_line, f"{name}: row {header_line} (header)", {})
    for j, col in enumerate(header):
        if col in head.index:
            raise ConfigError(f"{head.where}: column {col!r} appears twice")
        head.index[col] = j
    return head, rows, lines


def _pick(head: _Header, explicit: Sequence[str] | None, prefix: str, n: int | None, n_label: str, kind: str) -> list:
    """The state or control columns: ``explicit`` (each in the header), else ``prefix``0, 1, ..."""
    where, index = head.where, head.index
    if explicit is not None:
        cols = [c.strip() for c in explicit]
        for c in cols:
            if c not in index:
                raise ConfigError(f"{where}: missing {kind} column {c!r} (columns: {head.listing})")
        return cols
    numbered = sorted((int(m.group(1)), c) for c in head.columns if (m := re.fullmatch(prefix + r"(\d+)", c)))
    if not numbered:
        raise ConfigError(
            f"{where}: no {kind} columns: expected {prefix}0, {prefix}1, ... or pass "
            f"{kind}_columns= (columns: {head.listing})"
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


def _other_columns(head: _Header, states: list, controls: list) -> tuple[list, list, list]:
    """The xdot columns (none, or one per state), the trajectory-id column and the time column, checked."""
    where, index = head.where, head.index
    both = sorted(set(states) & set(controls))
    if both:
        raise ConfigError(f"{where}: column {both[0]!r} is both a state and a control column")
    xdots = sorted(c for c in head.columns if re.fullmatch(r"xdot\d+", c))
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
    return xdots, trajs, [c for c in ("t", "dt") if c in index]


def _read_csv(
    name: str,
    raw: bytes,
    nx: int | None,
    nu: int | None,
    state_columns: Sequence[str] | None,
    control_columns: Sequence[str] | None,
) -> tuple[dict, _At]:
    """The fields of a CSV log's bytes, and where its messages name sample i."""
    head, rows, lines = _csv_rows(name, raw)
    index = head.index
    states = _pick(head, state_columns, "x", nx, "nx", "state")
    controls = _pick(head, control_columns, "u", nu, "nu", "control")
    xdots, trajs, times = _other_columns(head, states, controls)

    def at(i: int, field: str) -> str:
        return f"{name}: row {lines[i]}: {field}"

    # All numeric columns in one pass, in header order, so that the first bad cell is the one reported.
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
        "ignored_columns": [c for c in head.columns if c not in used],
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
