"""snocp.data.logs: logged trajectories (npz, CSV) -> Dataset, and the one-line errors for bad logs.

The expected xdot is always computed here, independently, as (x[k+1] - x[k]) / dt within each
trajectory, or from a known linear system x[k+1] = x[k] + dt (A x[k] + B u[k]) so that the pairing
of u[k] with the step from x[k] to x[k+1] is checked too.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from snocp.data.logs import file_hash, load_log
from snocp.problem import ConfigError

A = np.array([[0.0, 1.0], [-2.0, -0.3]])
B = np.array([[0.0], [1.5]])


def rollout(lengths, dt, seed=0):
    """x, u, traj of Euler rollouts of xdot = A x + B u (trajectory ids 10, 11, ...)."""
    rng = np.random.default_rng(seed)
    xs, us, ids = [], [], []
    for i, n in enumerate(lengths):
        x = rng.uniform(-1, 1, 2)
        for _ in range(n):
            u = rng.uniform(-1, 1, 1)
            xs.append(x)
            us.append(u)
            ids.append(10 + i)
            x = x + dt * (A @ x + B @ u)
    return np.array(xs), np.array(us), np.array(ids)


def finite_difference(x, traj, dt):
    """Rows kept (all but the last of each trajectory) and their (x[k+1] - x[k]) / dt, by a plain loop."""
    keep, xdot = [], []
    dts = np.broadcast_to(np.asarray(dt, dtype=float), (len(x),))
    for k in range(len(x) - 1):
        if traj[k + 1] == traj[k]:
            keep.append(k)
            xdot.append((x[k + 1] - x[k]) / dts[k])
    return np.array(keep), np.array(xdot)


def write_csv(path, header, rows, blank_after=None):
    lines = [",".join(header)]
    for i, r in enumerate(rows):
        lines.append(",".join(str(v) for v in r))
        if blank_after is not None and i == blank_after:
            lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def error(path, **kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        load_log(path, **kwargs)
    msg = str(info.value)
    assert "\n" not in msg
    assert isinstance(info.value, ValueError)
    return msg


# ----------------------------------------------------------------------------- round trips
def test_npz_several_trajectories_forms_xdot_like_collection(tmp_path):
    dt = 0.05
    x, u, traj = rollout([6, 3, 9], dt)
    path = tmp_path / "log.npz"
    np.savez(path, x=x, u=u, traj=traj, dt=dt)
    ds = load_log(path)
    keep, xdot = finite_difference(x, traj, dt)
    assert len(keep) == 6 + 3 + 9 - 3
    np.testing.assert_allclose(ds.x, x[keep], rtol=0, atol=0)
    np.testing.assert_allclose(ds.u, u[keep], rtol=0, atol=0)
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-12, atol=1e-12)
    # u[k] is the control applied between x[k] and x[k+1]: the true dynamics at (x[k], u[k]).
    np.testing.assert_allclose(ds.xdot, ds.x @ A.T + ds.u @ B.T, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(ds.traj, np.repeat([0, 1, 2], [5, 2, 8]))
    raw = path.read_bytes()
    assert ds.meta["source"] == str(path)
    assert ds.meta["source_hash"] == hashlib.sha256(raw).hexdigest()[:12] == file_hash(path)
    assert ds.meta["dt"] == dt
    assert (ds.meta["samples"], ds.meta["trajectories"]) == (15, 3)
    assert ds.meta["mean_length"] == pytest.approx(5.0)
    assert ds.samples == 15 and ds.x.dtype == np.float64


def test_npz_without_traj_is_one_trajectory_and_dt_from_caller(tmp_path):
    x, u, _ = rollout([7], 0.1)
    path = tmp_path / "one.npz"
    np.savez(path, x=x, u=u)
    ds = load_log(path, dt=0.1, nx=2, nu=1)
    keep, xdot = finite_difference(x, np.zeros(len(x)), 0.1)
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-12)
    assert ds.meta["trajectories"] == 1 and ds.meta["samples"] == 6
    np.testing.assert_array_equal(ds.traj, np.zeros(6))


def test_npz_per_step_dt(tmp_path):
    x, u, traj = rollout([5, 5], 0.1)
    dts = np.linspace(0.05, 0.15, 10)
    path = tmp_path / "var.npz"
    np.savez(path, x=x, u=u, traj=traj, dt=dts)
    ds = load_log(path)
    keep, xdot = finite_difference(x, traj, dts)
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-12)
    assert ds.meta["dt_min"] == pytest.approx(dts[keep].min())
    assert ds.meta["dt_max"] == pytest.approx(dts[keep].max())


def test_npz_with_xdot_keeps_every_step(tmp_path):
    x, u, traj = rollout([4, 1, 3], 0.1)
    xdot = x @ A.T + u @ B.T
    path = tmp_path / "xd.npz"
    np.savez(path, x=x, u=u, traj=traj, xdot=xdot, dt=0.1)
    ds = load_log(path)
    np.testing.assert_array_equal(ds.xdot, xdot)  # taken as given, nothing dropped
    np.testing.assert_array_equal(ds.x, x)
    np.testing.assert_array_equal(ds.traj, np.repeat([0, 1, 2], [4, 1, 3]))
    assert ds.meta["samples"] == 8 and ds.meta["xdot"] == "file"


def test_csv_several_trajectories_with_dt_from_caller(tmp_path):
    dt = 0.02
    x, u, traj = rollout([5, 8], dt)
    # Columns in any order, an extra column ignored, 'episode' naming the trajectory.
    rows = [
        [repr(float(u[k, 0])), repr(float(x[k, 1])), f"ep{traj[k]}", "note", repr(float(x[k, 0]))]
        for k in range(len(x))
    ]
    path = write_csv(tmp_path / "log.csv", ["u0", "x1", "episode", "comment", "x0"], rows)
    ds = load_log(path, dt=dt)
    keep, xdot = finite_difference(x, traj, dt)
    np.testing.assert_array_equal(ds.x, x[keep])  # repr() round-trips floats exactly
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ds.xdot, ds.x @ A.T + ds.u @ B.T, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(ds.traj, np.repeat([0, 1], [4, 7]))
    assert ds.meta["trajectories"] == 2 and ds.meta["samples"] == 11 and ds.meta["dt"] == dt
    assert ds.meta["ignored_columns"] == ["comment"]
    assert ds.meta["source_hash"] == file_hash(path)


def test_csv_t_column(tmp_path):
    dt = 0.01
    x, u, traj = rollout([6, 4, 5], dt)
    t = np.concatenate([100.0 + dt * np.arange(6), dt * np.arange(4), 3.5 + dt * np.arange(5)])
    rows = [[traj[k], *map(repr, map(float, [t[k], *x[k], u[k, 0]]))] for k in range(len(x))]
    path = write_csv(tmp_path / "t.csv", ["trajectory", "t", "x0", "x1", "u0"], rows)
    ds = load_log(path)
    keep, xdot = finite_difference(x, traj, dt)
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-9)  # t differences carry float rounding
    np.testing.assert_allclose(ds.xdot, ds.x @ A.T + ds.u @ B.T, rtol=1e-6, atol=1e-9)
    assert ds.meta["dt"] == pytest.approx(dt, rel=1e-9)
    assert ds.meta["trajectories"] == 3 and ds.meta["samples"] == 12
    assert load_log(path, dt=dt).meta["dt"] == dt  # the caller's dt agrees with the t column


def test_csv_dt_column_and_xdot_columns_and_named_columns(tmp_path):
    x, u, traj = rollout([3, 2], 0.1)
    xdot = x @ A.T + u @ B.T
    rows = [[traj[k], 0.1, *x[k], u[k, 0], *xdot[k]] for k in range(len(x))]
    path = write_csv(tmp_path / "n.csv", ["traj", "dt", "pos", "vel", "force", "xdot0", "xdot1"], rows)
    ds = load_log(path, state_columns=["pos", "vel"], control_columns=["force"], nx=2, nu=1)
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-15)
    np.testing.assert_allclose(ds.x, x, rtol=1e-15)
    assert ds.meta["samples"] == 5 and ds.meta["dt"] == 0.1
    assert ds.meta["state_columns"] == ["pos", "vel"] and ds.meta["control_columns"] == ["force"]
    # Without xdot columns the dt column forms it.
    path2 = write_csv(tmp_path / "n2.csv", ["traj", "dt", "pos", "vel", "force"], [r[:5] for r in rows])
    ds2 = load_log(path2, state_columns=["pos", "vel"], control_columns=["force"])
    keep, fd = finite_difference(x, traj, 0.1)
    np.testing.assert_allclose(ds2.xdot, fd, rtol=1e-9)


def _no_last_control(u, traj):
    """u with NaN on the last row of each trajectory (a log that ends each run with a state only)."""
    u = u.astype(float).copy()
    last = [k for k in range(len(traj)) if k == len(traj) - 1 or traj[k + 1] != traj[k]]
    u[last] = np.nan
    return u, last


def test_npz_last_row_of_each_trajectory_may_hold_no_control(tmp_path):
    dt = 0.05
    x, u, traj = rollout([6, 3, 9], dt)
    full = tmp_path / "full.npz"
    np.savez(full, x=x, u=u, traj=traj, dt=dt)
    u_nan, last = _no_last_control(u, traj)
    path = tmp_path / "log.npz"
    np.savez(path, x=x, u=u_nan, traj=traj, dt=dt)
    ds, ref = load_log(path), load_log(full)
    for a, b in ((ds.x, ref.x), (ds.u, ref.u), (ds.xdot, ref.xdot), (ds.traj, ref.traj)):
        np.testing.assert_array_equal(a, b)  # the rows without a control are the dropped ones
    assert np.isfinite(ds.u).all() and ds.meta["samples"] == 15
    # Without traj: one trajectory, so only the file's last row may lack its control.
    np.savez(path, x=x, u=np.vstack([u[:-1], [[np.nan]]]), dt=dt)
    assert load_log(path).meta["samples"] == len(x) - 1
    # With xdot in the file the row without a control is dropped too (no sample without u).
    xdot = x @ A.T + u @ B.T
    np.savez(path, x=x, u=u_nan, traj=traj, xdot=xdot, dt=dt)
    ds = load_log(path)
    keep = np.setdiff1d(np.arange(len(x)), last)
    np.testing.assert_array_equal(ds.xdot, xdot[keep])
    np.testing.assert_array_equal(ds.u, u[keep])


def test_npz_no_control_elsewhere_is_an_error(tmp_path):
    x, u, traj = rollout([6, 3], 0.1)
    u_nan, _ = _no_last_control(u, traj)
    u_nan[2, 0] = np.nan  # not a trajectory's last row
    path = tmp_path / "log.npz"
    np.savez(path, x=x, u=u_nan, traj=traj, dt=0.1)
    assert error(path) == (
        f"{path}: u: expected finite values, got nan at index (2, 0) (only the last row of each "
        "trajectory may hold no control)"
    )
    u_inf, _ = _no_last_control(u, traj)
    u_inf[5, 0] = np.inf  # a last row, but inf is not "no control"
    np.savez(path, x=x, u=u_inf, traj=traj, dt=0.1)
    assert error(path) == f"{path}: u: expected finite values, got inf at index (5, 0)"
    x_nan = x.copy()
    x_nan[5, 1] = np.nan  # the last row's state is still needed
    np.savez(path, x=x_nan, u=u_nan, traj=traj, dt=0.1)
    assert error(path) == f"{path}: x: expected finite values, got nan at index (5, 1)"


@pytest.mark.parametrize("blank", ["", "nan", "NaN"])
def test_csv_last_row_of_each_trajectory_may_hold_no_control(tmp_path, blank):
    dt = 0.02
    x, u, traj = rollout([5, 8], dt)
    _, last = _no_last_control(u, traj)
    rows = [
        [traj[k], *map(repr, map(float, x[k])), blank if k in last else repr(float(u[k, 0]))] for k in range(len(x))
    ]
    path = write_csv(tmp_path / "log.csv", ["traj", "x0", "x1", "u0"], rows)
    ds = load_log(path, dt=dt)
    keep, xdot = finite_difference(x, traj, dt)
    np.testing.assert_array_equal(ds.x, x[keep])
    np.testing.assert_array_equal(ds.u, u[keep])
    np.testing.assert_allclose(ds.xdot, xdot, rtol=1e-12, atol=1e-12)
    assert ds.meta["samples"] == 11
    # the same cell on another row: an error naming the rule
    rows[2][3] = blank
    write_csv(path, ["traj", "x0", "x1", "u0"], rows)
    what = "a number" if blank == "" else "a finite number"
    assert error(path, dt=dt) == (
        f"{path}: row 4: u0: expected {what}, got {blank!r} (only the last row of each trajectory may hold no control)"
    )


def test_csv_last_row_without_traj_column_and_with_xdot(csvlog):
    # no traj column: one trajectory, whose last row (line 21) may lack its controls
    rows = [[0.1 * k, 0.2 * k, 0.5, -0.5] for k in range(20)]
    rows[-1][2:] = ["", ""]
    path = csvlog(header=["x0", "x1", "u0", "u1"], rows=rows)
    assert load_log(path, dt=0.1).meta["samples"] == 19
    rows[-2][3] = ""
    path = csvlog(header=["x0", "x1", "u0", "u1"], rows=rows)
    assert error(path, dt=0.1) == (
        "data/log.csv: row 20: u1: expected a number, got '' (only the last row of each trajectory may hold no control)"
    )
    # with xdot columns every row is a sample, but not one without a control
    rows = [[k // 10, 0.1 * k, 0.2 * k, 0.5, -0.5, 1.0, 2.0] for k in range(20)]
    rows[9][3:5] = ["nan", "nan"]
    path = csvlog(header=["traj", "x0", "x1", "u0", "u1", "xdot0", "xdot1"], rows=rows)
    ds = load_log(path, dt=0.1)
    assert ds.meta["samples"] == 19 and np.isfinite(ds.u).all()
    np.testing.assert_array_equal(ds.traj, np.repeat([0, 1], [9, 10]))


def test_file_hash_follows_content(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("x0,u0\n1,2\n")
    h = file_hash(p)
    assert h == hashlib.sha256(p.read_bytes()).hexdigest()[:12] and len(h) == 12
    p.write_text("x0,u0\n1,3\n")
    assert file_hash(p) != h


def test_import_does_not_pull_torch():
    code = "import sys, snocp.data.logs; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


# ----------------------------------------------------------------------------- npz errors
@pytest.fixture
def npz(tmp_path, monkeypatch):
    """Write log.npz in the working directory from arrays; return its (relative) name."""
    monkeypatch.chdir(tmp_path)
    x, u, traj = rollout([5, 5], 0.1)
    base = {"x": x, "u": u, "traj": traj, "dt": np.float64(0.1)}

    def make(drop=(), **over):
        arrays = {k: v for k, v in {**base, **over}.items() if k not in drop}
        np.savez("log.npz", **arrays)
        return "log.npz"

    return make


def test_npz_wrong_state_dimension_message(npz):
    assert error(npz(x=np.zeros((10, 3))), nx=4) == "log.npz: x: expected a (S, 4) array, got shape (10, 3)"


@pytest.mark.parametrize("drop", ["x", "u"])
def test_npz_missing_array(npz, drop):
    msg = error(npz(drop=(drop,)))
    assert msg.startswith(f"log.npz: {drop}: missing array")


@pytest.mark.parametrize(
    "over, kwargs, field, shape",
    [
        ({"x": np.zeros(10)}, {}, "x", "(10,)"),
        ({"u": np.zeros((9, 1))}, {}, "u", "(9, 1)"),
        ({}, {"nu": 2}, "u", "(10, 1)"),
        ({"u": np.zeros(10)}, {}, "u", "(10,)"),
        ({"xdot": np.zeros((10, 3))}, {}, "xdot", "(10, 3)"),
        ({"traj": np.zeros((10, 1))}, {}, "traj", "(10, 1)"),
        ({"dt": np.full(4, 0.1)}, {}, "dt", "(4,)"),
    ],
)
def test_npz_wrong_shapes(npz, over, kwargs, field, shape):
    msg = error(npz(**over), **kwargs)
    assert msg.startswith(f"log.npz: {field}: expected a") and msg.endswith(f"got shape {shape}")


@pytest.mark.parametrize(
    "field, index, shown", [("x", (3, 1), "(3, 1)"), ("u", (7, 0), "(7, 0)"), ("xdot", (2, 0), "(2, 0)")]
)
def test_npz_non_finite(npz, field, index, shown):
    a = np.ones((10, 2 if field != "u" else 1))
    a[index] = np.nan
    a[9, 0] = np.inf  # a later bad value: the first one is reported
    hint = " (only the last row of each trajectory may hold no control)" if field == "u" else ""
    assert error(npz(**{field: a})) == f"log.npz: {field}: expected finite values, got nan at index {shown}{hint}"


def test_npz_non_numeric_and_object_arrays(npz):
    assert error(npz(u=np.array([["a"]] * 10))) == "log.npz: u: expected a numeric array, got dtype <U1"
    obj = np.empty((10, 2), dtype=object)
    obj[:] = 1.0
    assert error(npz(x=obj)).startswith("log.npz: x: cannot read the array")
    assert error(npz(traj=np.full(10, 0.5))) == "log.npz: traj: index 0: expected an integer trajectory id, got 0.5"


@pytest.mark.parametrize("dt", [0.0, np.nan, -1.0, np.inf])
def test_npz_bad_scalar_dt(npz, dt):
    assert error(npz(dt=np.float64(dt))) == f"log.npz: dt: expected a positive finite time step, got {dt}"


def test_npz_bad_per_step_dt_names_index(npz):
    dts = np.full(10, 0.1)
    dts[4] = -0.1
    assert error(npz(dt=dts)) == "log.npz: dt: index 4: expected a positive finite time step, got -0.1"


def test_npz_no_dt_anywhere(npz):
    msg = error(npz(drop=("dt",)))
    assert msg.startswith("log.npz: dt: no time step") and "array" in msg


def test_npz_dt_contradicts_caller(npz):
    msg = error(npz(), dt=0.2)
    assert msg == "log.npz: dt: the file's time step 0.1 contradicts dt=0.2 given by the caller"
    dts = np.full(10, 0.1)
    dts[3] = 0.100001
    assert error(npz(dt=dts), dt=0.1).startswith("log.npz: dt: index 3: the file's time step 0.100001 contradicts")
    assert load_log(npz(), dt=0.1).meta["dt"] == 0.1


def test_npz_short_trajectory(npz):
    traj = np.array([0, 0, 0, 0, 1, 2, 2, 2, 2, 2])
    msg = error(npz(traj=traj))
    assert msg.startswith("log.npz: traj: index 4: trajectory 1 has 1 step; forming xdot needs at least 2")


def test_npz_non_contiguous_trajectory(npz):
    traj = np.array([0, 0, 0, 1, 1, 1, 0, 0, 2, 2])
    msg = error(npz(traj=traj))
    assert msg.startswith("log.npz: traj: index 6: trajectory 0 resumes after another trajectory")


def test_npz_state_columns_rejected(npz):
    assert error(npz(), state_columns=["a", "b"]).startswith("log.npz: state_columns: only a CSV file")


# ----------------------------------------------------------------------------- csv errors
HEADER = ["traj", "x0", "x1", "u0", "u1"]


def good_rows(n=20):
    return [[k // 10, 0.1 * k, 0.2 * k, 0.5, -0.5] for k in range(n)]


@pytest.fixture
def csvlog(tmp_path, monkeypatch):
    """Write data/log.csv (relative) with HEADER and 20 rows, rows edited by (line, column) = value."""
    monkeypatch.chdir(tmp_path)

    def make(edits=None, header=HEADER, rows=None, **kw):
        rows = [list(r) for r in (rows if rows is not None else good_rows())]
        for (line, col), value in (edits or {}).items():
            rows[line - 2][header.index(col)] = value  # line 1 is the header
        return str(write_csv(tmp_path / "data" / "log.csv", header, rows, **kw).relative_to(tmp_path))

    return make


def test_csv_non_finite_message(csvlog):
    assert error(csvlog({(17, "x1"): "nan"}), dt=0.1) == "data/log.csv: row 17: x1: expected a finite number, got 'nan'"
    assert error(csvlog({(17, "u1"): "nan"}), dt=0.1) == (
        "data/log.csv: row 17: u1: expected a finite number, got 'nan' (only the last row of each trajectory may "
        "hold no control)"
    )


@pytest.mark.parametrize(
    "value, what",
    [
        ("abc", "expected a number, got 'abc'"),
        ("", "expected a number, got ''"),
        ("inf", "expected a finite number, got 'inf'"),
    ],
)
def test_csv_bad_cells(csvlog, value, what):
    # a bad cell in a later row of an earlier column must not win over the first bad row
    path = csvlog({(5, "x1"): value, (9, "x0"): "oops"})
    assert error(path, dt=0.1) == f"data/log.csv: row 5: x1: {what}"


def test_csv_row_numbers_count_blank_lines(csvlog):
    # a blank line after data row 3 (line 4) shifts every later line by one
    path = csvlog({(8, "x0"): "nan"}, blank_after=2)
    assert error(path, dt=0.1) == "data/log.csv: row 9: x0: expected a finite number, got 'nan'"


def test_csv_wrong_field_count(csvlog):
    rows = good_rows()
    rows[6] = rows[6][:4]
    assert error(csvlog(rows=rows), dt=0.1) == "data/log.csv: row 8: expected 5 fields as in the header, got 4"


@pytest.mark.parametrize(
    "header, kwargs, expect",
    [
        (["traj", "x0", "x1", "a", "b"], {}, "row 1 (header): no control columns"),
        (["traj", "x0", "x2", "u0", "u1"], {}, "row 1 (header): missing state column 'x1'"),
        (["traj", "x0", "x1", "u0", "u1"], {"nx": 3}, "row 1 (header): missing state column 'x2'"),
        (["traj", "x0", "x1", "u0", "u1"], {"nu": 1}, "row 1 (header): unexpected control column 'u1' but nu=1"),
        (
            ["traj", "x0", "x1", "u0", "u1"],
            {"state_columns": ["x0", "theta"]},
            "row 1 (header): missing state column 'theta'",
        ),
        (["traj", "x0", "x0", "u0", "u1"], {}, "row 1 (header): column 'x0' appears twice"),
        (["traj", "x0", "x1", "u0", "episode"], {}, "row 1 (header): columns 'traj' and 'episode' both name"),
        (["t", "x0", "x1", "u0", "dt"], {}, "row 1 (header): columns 't' and 'dt' both give the time"),
        (["traj", "x0", "x1", "u0", "xdot0"], {}, "row 1 (header): missing column 'xdot1'"),
    ],
)
def test_csv_header_errors(csvlog, header, kwargs, expect):
    msg = error(csvlog(header=header), dt=0.1, **kwargs)
    assert msg.startswith(f"data/log.csv: {expect}"), msg


def test_csv_state_columns_count_against_nx(csvlog):
    msg = error(csvlog(), dt=0.1, nx=3, state_columns=["x0", "x1"])
    assert msg == "data/log.csv: state_columns: 2 names given but nx=3"


@pytest.mark.parametrize(
    "value, expect",
    [
        ("0", "row 6: dt: expected a positive finite time step, got 0.0"),
        ("-0.1", "row 6: dt: expected a positive finite time step, got -0.1"),
        ("nan", "row 6: dt: expected a finite number, got 'nan'"),
    ],
)
def test_csv_bad_dt_column(csvlog, value, expect):
    rows = [r + [0.1] for r in good_rows()]
    path = csvlog({(6, "dt"): value}, header=HEADER + ["dt"], rows=rows)
    assert error(path).startswith(f"data/log.csv: {expect}")


def t_rows(dt=0.1):
    return [r + [round(dt * (k % 10), 12)] for k, r in enumerate(good_rows())]


def test_csv_t_must_increase(csvlog):
    path = csvlog({(7, "t"): "0.4"}, header=HEADER + ["t"], rows=t_rows())  # row 6 has t = 0.4
    assert error(path).startswith("data/log.csv: row 7: t: time must increase within a trajectory, got 0.4 after 0.4")


def test_csv_t_step_must_be_constant(csvlog):
    path = csvlog({(16, "t"): "0.4000005"}, header=HEADER + ["t"], rows=t_rows())  # 2nd trajectory: 0.4 expected
    msg = error(path)
    assert msg.startswith("data/log.csv: row 16: t: time step 0.1000005 differs from the trajectory's first step 0.1")
    # within the relative tolerance it is accepted
    assert load_log(csvlog({(16, "t"): "0.40000000001"}, header=HEADER + ["t"], rows=t_rows())).meta["samples"] == 18


def test_csv_t_contradicts_caller_dt(csvlog):
    path = csvlog(header=HEADER + ["t"], rows=t_rows(0.05))
    assert error(path, dt=0.1).startswith("data/log.csv: row 3: t: the file's time step 0.05 contradicts dt=0.1")


def test_csv_no_dt(csvlog):
    msg = error(csvlog())
    assert msg.startswith("data/log.csv: dt: no time step") and "column" in msg
    rows = [[k, 1.0, 2.0, 0.5, 0.5, 0.0, 0.0, 0.3] for k in range(3)]  # one row per trajectory: t gives no step
    path = csvlog(header=HEADER + ["xdot0", "xdot1", "t"], rows=rows)
    assert error(path).startswith("data/log.csv: t: no time step: every trajectory has a single row")
    assert load_log(path, dt=0.1).meta["samples"] == 3


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan"), float("inf")])
def test_caller_dt_must_be_positive_finite(csvlog, dt):
    assert error(csvlog(), dt=dt).startswith("data/log.csv: dt: expected a positive finite time step")


def test_csv_short_trajectory(csvlog):
    rows = good_rows()
    rows[10][0] = 7  # row 12: trajectory 7 of one step between 0 and 1
    assert error(csvlog(rows=rows), dt=0.1).startswith(
        "data/log.csv: row 12: traj: trajectory '7' has 1 step; forming xdot needs at least 2"
    )
    # with xdot columns a one-step trajectory is fine: nothing is differenced
    rows = [r + [0.0, 0.0] for r in rows]
    assert load_log(csvlog(rows=rows, header=HEADER + ["xdot0", "xdot1"]), dt=0.1).meta["trajectories"] == 3


def test_csv_single_row_without_traj(csvlog):
    path = csvlog(header=["x0", "u0"], rows=[[1.0, 2.0]])
    assert error(path, dt=0.1) == (
        "data/log.csv: the log has 1 step; forming xdot needs at least 2 (or give xdot in the file)"
    )


def test_csv_non_contiguous_trajectory(csvlog):
    rows = good_rows()
    rows[15][0] = 0  # row 17: trajectory 0 again, inside trajectory 1
    assert error(csvlog(rows=rows), dt=0.1).startswith(
        "data/log.csv: row 17: traj: trajectory '0' resumes after another trajectory"
    )


def test_csv_empty_id(csvlog):
    assert error(csvlog({(4, "traj"): ""}), dt=0.1) == "data/log.csv: row 4: traj: expected a trajectory id, got ''"


# ----------------------------------------------------------------------------- file-level errors
def test_unknown_extension(tmp_path):
    p = tmp_path / "log.txt"
    p.write_text("x0,u0\n1,2\n")
    assert error(p, dt=0.1) == f"{p}: unknown file type '.txt': expected one of .npz, .csv"


def test_missing_file_and_directory(tmp_path):
    assert error(tmp_path / "nope.csv").startswith(f"{tmp_path / 'nope.csv'}: cannot read the file")
    d = tmp_path / "dir.npz"
    d.mkdir()
    assert error(d).startswith(f"{d}: cannot read the file")


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_empty_file(tmp_path, suffix):
    p = tmp_path / f"e{suffix}"
    p.write_bytes(b"")
    assert error(p, dt=0.1) == f"{p}: empty file"


def test_header_only_and_blank_csv(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text("traj,x0,u0\n")
    assert error(p, dt=0.1) == f"{p}: no data rows after the header (row 1)"
    p.write_text("\n\n")
    assert error(p, dt=0.1) == f"{p}: empty file (no header)"


def test_unreadable_contents(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"this is not a zip archive")
    assert error(p).startswith(f"{p}: not a readable .npz file")
    q = tmp_path / "arr.npz"
    with open(q, "wb") as fh:
        np.save(fh, np.zeros(3))  # a .npy under an .npz name
    assert error(q).startswith(f"{q}: not an .npz archive")
    c = tmp_path / "latin.csv"
    c.write_bytes("x0,u0\n1,\xe9\n".encode("latin-1"))
    assert error(c, dt=0.1).startswith(f"{c}: not a UTF-8 text file")


def test_bom_and_crlf_csv_are_read(tmp_path):
    p = tmp_path / "excel.csv"
    p.write_bytes(b"\xef\xbb\xbfx0,u0\r\n0,1\r\n1,1\r\n3,1\r\n")
    ds = load_log(p, dt=0.5)
    np.testing.assert_allclose(ds.xdot[:, 0], [2.0, 4.0])
    assert os.path.basename(ds.meta["source"]) == "excel.csv"
