"""The ``.npz`` log format (``snocp.data.logs``): arrays ``x``, ``u`` and optionally ``xdot``,
``traj``, ``dt`` or ``t``, read into the fields ``snocp.data.log_common._assemble`` takes."""

from __future__ import annotations

import io
import zipfile

import numpy as np

from snocp.data.log_common import NO_CONTROL, _At, _last_rows, _one_line
from snocp.util.errors import ConfigError


def _read_npz(name: str, raw: bytes, nx: int | None, nu: int | None) -> tuple[dict, _At]:
    """The fields of an .npz log's bytes, and where its messages name sample i."""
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


def _traj_npz(name: str, a: np.ndarray, S: int) -> list:
    """The ``traj`` array's ids as a list (an integer or a string per step)."""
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
