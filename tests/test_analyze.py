"""snocp.runs.analysis: the plants' true Jacobians, the model's derivatives, and the analysis outputs."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from snocp.data import dataset as dataset_mod
from snocp.model import export
from snocp.problem import load_problem
from snocp.runs.analysis import comparison, metrics, sets, tables, truth, verdict
from snocp.runs.analysis.analyze import analyze

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def arm_problem():
    return load_problem(ROOT / "problems" / "arm_reach.yaml")


def _fd(fn, z, h=1e-6):
    return np.stack([(fn(z + h * e) - fn(z - h * e)) / (2 * h) for e in np.eye(len(z))], axis=1)


# ----------------------------------------------------------------------------- the truth
def _arm_mass(q2, m=1.0, l=0.5, inertia=1.0 * 0.5**2 / 12):
    """The two-link arm module docstring's M(q) (I = m l^2 / 12; the URDF's izz rounds it to 0.02083)."""
    lc = l / 2
    c = math.cos(q2)
    m11 = 2 * inertia + m * lc**2 + m * (l**2 + lc**2 + 2 * l * lc * c)
    m12 = inertia + m * (lc**2 + l * lc * c)
    return np.array([[m11, m12], [m12, inertia + m * lc**2]])


def _arm_f(z, m=1.0, l=0.5):
    """Textbook planar two-link arm: qdd = M^-1 (tau - b), b = (-h (2 qd1 qd2 + qd2^2), h qd1^2)."""
    q1, v1, q2, v2, t1, t2 = z
    h = m * l * (l / 2) * math.sin(q2)
    b = np.array([-h * (2 * v1 * v2 + v2**2), h * v1**2])
    qdd = np.linalg.solve(_arm_mass(q2), np.array([t1, t2]) - b)
    return np.array([v1, qdd[0], v2, qdd[1]])


def test_arm_truth_at_rest_is_kinematics_and_inverse_mass(arm_problem):
    x = np.array([0.4, 0.0, -1.1, 0.0])
    A, B = truth.true_jacobians(arm_problem, x, np.zeros(2))
    assert A.shape == (4, 4) and B.shape == (4, 2)
    e = np.eye(4)
    np.testing.assert_allclose(A[0], e[1], atol=1e-8)  # d(theta1)/dt = theta1_dot
    np.testing.assert_allclose(A[2], e[3], atol=1e-8)  # d(theta2)/dt = theta2_dot
    np.testing.assert_allclose(A[[1, 3]], 0.0, atol=1e-6)  # at rest, no gravity: qdd does not move
    Minv = np.linalg.inv(_arm_mass(x[2]))
    np.testing.assert_allclose(B[[1, 3]], Minv, rtol=1e-10)  # d(qdd)/d(tau) = M^-1
    np.testing.assert_allclose(B[[0, 2]], 0.0, atol=1e-8)


def test_arm_truth_matches_an_analytic_arm_away_from_rest(arm_problem):
    rng = np.random.default_rng(3)
    x = rng.uniform([-2, -4, -2, -4], [2, 4, 2, 4], size=(5, 4))
    u = rng.uniform(-1.5, 1.5, size=(5, 2))
    A, B = truth.true_jacobians(arm_problem, x, u)
    assert A.shape == (5, 4, 4) and B.shape == (5, 4, 2)
    for k in range(5):
        J = _fd(_arm_f, np.concatenate([x[k], u[k]]), 1e-5)
        np.testing.assert_allclose(A[k], J[:, :4], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(B[k], J[:, 4:], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            truth.true_vector_field(arm_problem, x[k], u[k]),
            _arm_f(np.concatenate([x[k], u[k]])),
            rtol=1e-10,
            atol=1e-12,
        )


def test_cartpole_truth_is_the_jacobian_of_the_vector_field():
    from snocp.plants.envs.cartpole_swingup import dynamics

    problem = load_problem(ROOT / "problems" / "cartpole_swingup.yaml")
    rng = np.random.default_rng(0)
    x, u = rng.uniform(-3, 3, size=(6, 4)), rng.uniform(-10, 10, size=(6, 1))
    A, B = truth.true_jacobians(problem, x, u)
    assert A.shape == (6, 4, 4) and B.shape == (6, 4, 1)
    np.testing.assert_allclose(truth.true_vector_field(problem, x, u), dynamics(x, u), rtol=1e-12, atol=1e-12)
    for k in range(6):  # independent: finite differences of the numpy vector field
        J = _fd(lambda z: dynamics(z[:4], z[4:]), np.concatenate([x[k], u[k]]))
        np.testing.assert_allclose(np.hstack([A[k], B[k]]), J, atol=1e-6)
    # the analytic entries, exactly: d(theta_ddot)/d(theta) = (u sin(theta) - g cos(theta)) / l
    from snocp.plants.envs.cartpole_swingup import GRAVITY, LENGTH

    th, a = x[:, 2], u[:, 0]
    np.testing.assert_allclose(A[:, 3, 2], (a * np.sin(th) - GRAVITY * np.cos(th)) / LENGTH, rtol=1e-12)
    np.testing.assert_allclose(B[:, 3, 0], -np.cos(th) / LENGTH, rtol=1e-12)
    # one sample: 1-D in, 2-D out
    A0, B0 = truth.true_jacobians(problem, x[0], u[0])
    np.testing.assert_array_equal(A0, A[0])
    np.testing.assert_array_equal(B0, B[0])


def test_mountain_car_truth_is_the_euler_consistent_step():
    from snocp.plants.envs.mountain_car import true_step

    problem = load_problem(ROOT / "problems" / "mountain_car.yaml")
    x, u = np.array([-0.7, 0.01]), np.array([0.3])  # far from every clip
    A, B = truth.true_jacobians(problem, x, u)
    J = _fd(lambda z: true_step(z[:2], z[2:])[0] - z[:2], np.concatenate([x, u]))
    np.testing.assert_allclose(np.hstack([A, B]), J, atol=1e-8)
    Ap, Bp, g = truth.plant_step(problem, x, u)  # dt = 1: the same map
    np.testing.assert_allclose(np.hstack([Ap, Bp]), J, atol=1e-8)
    np.testing.assert_allclose(g, true_step(x, u)[0] - x, atol=1e-12)


@pytest.mark.parametrize("problem_file, atol", [("cartpole_swingup.yaml", 1e-6), ("arm_reach.yaml", 2e-2)])
def test_plant_step_is_the_jacobian_of_the_simulators_own_step(problem_file, atol):
    """The CasADi one-step map against central differences of the simulator through its state
    setter (the cart-pole's RK4 is the same map; PyBullet's arm agrees to its integrator)."""
    problem = load_problem(ROOT / "problems" / problem_file)
    rng = np.random.default_rng(4)
    x = rng.uniform(-1.5, 1.5, size=(3, problem.nx))
    u = rng.uniform(problem.ocp.u_lower, problem.ocp.u_upper, size=(3, problem.nu)) * 0.8
    A, B, g = truth.plant_step(problem, x, u)
    with truth.SimulatorStep(problem) as sim:
        assert sim.h == truth.FD_STEP  # both keep a float64 state
        Af, Bf, gf = sim(x, u)
    scale = max(np.abs(A).max(), np.abs(B).max())
    np.testing.assert_allclose(A, Af, atol=atol * scale)
    np.testing.assert_allclose(B, Bf, atol=atol * scale)
    np.testing.assert_allclose(g, gf, atol=atol * np.abs(g).max())
    # the plant step is close to the continuous-time truth (an O(dt) floor), not equal to it
    At, _ = truth.true_jacobians(problem, x, u)
    assert 0 < np.median(metrics.rel_error(A, At)) < 0.3


# ----------------------------------------------------------------------------- the model
def _linear_net(nx, nu, A0, B0, WA=None, WB=None, x_offset=None):
    """A one-layer 'network' with A(z) = reshape_rowmajor(WA z + vec A0), likewise B."""
    nz = nx + nu
    WA = np.zeros((nx * nx, nz)) if WA is None else WA
    WB = np.zeros((nx * nu, nz)) if WB is None else WB
    return export.NetWeights(
        nx,
        nu,
        ((WA, np.asarray(A0, float).ravel()),),
        ((WB, np.asarray(B0, float).ravel()),),
        "tanh",
        tuple(x_offset if x_offset is not None else [0.0] * nx),
    )


def test_model_derivatives_are_A_B_and_the_exact_jacobian(tmp_path):
    rng = np.random.default_rng(1)
    nx, nu = 3, 2
    A0, B0 = rng.normal(size=(nx, nx)), rng.normal(size=(nx, nu))
    WA, WB = rng.normal(size=(nx * nx, nx + nu)), rng.normal(size=(nx * nu, nx + nu))
    xo = np.array([0.3, -0.2, 0.1])
    export.export_all(_linear_net(nx, nu, A0, B0, WA, WB, xo), tmp_path)
    x, u = rng.normal(size=(4, nx)), rng.normal(size=(4, nu))

    def AB(z):
        return (WA @ z + A0.ravel()).reshape(nx, nx), (WB @ z + B0.ravel()).reshape(nx, nu)

    def f(z):
        A, B = AB(z)
        return A @ (z[:nx] - xo) + B @ z[nx:]

    d = comparison.model_derivatives(tmp_path, x, u)
    for k in range(4):
        z = np.concatenate([x[k], u[k]])
        A, B = AB(z)
        np.testing.assert_allclose(d["structured"][0][k], A, atol=1e-12)
        np.testing.assert_allclose(d["structured"][1][k], B, atol=1e-12)
        J = _fd(f, z)
        np.testing.assert_allclose(d["autodiff"][0][k], J[:, :nx], atol=1e-7)
        np.testing.assert_allclose(d["autodiff"][1][k], J[:, nx:], atol=1e-7)
        np.testing.assert_allclose(d["f"][k], f(z), atol=1e-12)
    assert not np.allclose(d["structured"][0], d["autodiff"][0])


@pytest.mark.parametrize("problem_file", ["arm_reach.yaml", "cartpole_swingup.yaml"])
def test_compare_is_zero_for_the_plants_own_linearisation_and_not_for_its_transpose(tmp_path, problem_file):
    problem = load_problem(ROOT / "problems" / problem_file)
    x = np.array([0.5, 1.5, 2.0, -2.0])
    u = np.full(problem.nu, 0.7)
    At, Bt = truth.true_jacobians(problem, x, u)
    good, bad = tmp_path / "good", tmp_path / "bad"
    export.export_all(_linear_net(problem.nx, problem.nu, At, Bt), good)
    export.export_all(_linear_net(problem.nx, problem.nu, At.T, Bt), bad)
    c = comparison.compare(problem, good, x[None], u[None])
    for src in metrics.SOURCES:
        for blk in metrics.BLOCKS:
            assert c["rel"][src][blk][0] < 1e-9
            assert c["cos"][src][blk][0] == pytest.approx(1.0, abs=1e-9)
    c_bad = comparison.compare(problem, bad, x[None], u[None])
    assert c_bad["rel"]["structured"]["A"][0] > 0.5
    assert c_bad["rel"]["structured"]["B"][0] < 1e-9
    # the plant's own one-step quotient is close to the truth, its transpose is not
    assert c["rel"]["plant_step"]["A"][0] < 0.3 < metrics.rel_error(c["J"]["plant_step"]["A"][0].T, At)


def test_metrics():
    T = np.array([[[3.0, 0.0], [0.0, 4.0]]])
    assert metrics.rel_error(T, T)[0] == 0.0
    assert metrics.rel_error(2 * T, T)[0] == pytest.approx(1.0)
    assert metrics.cosine(2 * T, T)[0] == pytest.approx(1.0)
    assert metrics.cosine(-T, T)[0] == pytest.approx(-1.0)
    assert np.isnan(metrics.rel_error(T, 0 * T)[0])


# ----------------------------------------------------------------------------- analyze
def _results_dir_sharing_cache(small_arm, tmp_path: Path) -> Path:
    """A fresh results dir whose cache is the fixture's (no retraining, nothing shared written)."""
    _, _, results = small_arm
    out = tmp_path / "results"
    out.mkdir()
    os.symlink(Path(results).resolve() / "cache", out / "cache")
    return out


def _write_steps(path: Path, problem, X, U, mode_of_row):
    path.parent.mkdir(parents=True, exist_ok=True)
    head = [
        "mode",
        "episode",
        "step",
        *[f"x{i}" for i in range(problem.nx)],
        *[f"u{i}" for i in range(problem.nu)],
        "status",
    ]
    lines = [",".join(head)]
    for k, (x, u) in enumerate(zip(X, U)):
        lines.append(
            ",".join(
                [mode_of_row(k), "0", str(k), *[f"{v:.6g}" for v in x], *[f"{v:.6g}" for v in u], "Solve_Succeeded"]
            )
        )
    path.write_text("\n".join(lines) + "\n")


def _all_stats_finite(set_result):
    for blk in metrics.BLOCKS:
        for name in (*metrics.SOURCES, *metrics.REFERENCES):
            e = set_result["blocks"][blk][name]
            for key in ("rel_error", "cosine", "abs_error"):
                for q in ("median", "p10", "p90"):
                    assert math.isfinite(e[key][q]), (blk, name, key, q)


def test_analyze_small_arm_writes_json_and_png(small_arm, tmp_path):
    problem, art, _ = small_arm
    results = _results_dir_sharing_cache(small_arm, tmp_path)
    r = analyze(problem, results, samples=30, seed=0, progress=False)
    assert r["truth"].startswith("casadi.jacobian of the continuous-time vector field snocp.plants.envs.two_link_arm")
    out_dir = results / problem.name / "latest-analyze"
    assert r["sets"]["closed_loop"]["skipped"] and "steps.csv" in r["sets"]["closed_loop"]["notes"][0]
    for name in ("random", "data"):
        s = r["sets"][name]
        assert not s["skipped"] and s["count"] == 30
        _all_stats_finite(s)
        # two different derivatives of the same network
        assert s["blocks"]["A"]["structured"]["rel_error"] != s["blocks"]["A"]["autodiff"]["rel_error"]
    on_disk = json.loads((out_dir / "jacobians.json").read_text())
    assert on_disk["sets"]["data"]["blocks"]["A"]["structured"] == r["sets"]["data"]["blocks"]["A"]["structured"]
    assert (out_dir / "jacobians.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out_dir.glob(".*.tmp*"))
    text = tables.table(r)
    assert "random" in text and "structured" in text and "closed_loop: skipped" in text
    # the verdict reads the data set's medians
    pred = r["sets"]["data"]["prediction"]["rel_error"]["median"]
    word = "good" if pred <= verdict.PREDICTION_GOOD else "fair" if pred <= verdict.PREDICTION_POOR else "poor"
    assert f"- the fit is {word}: one-step error {pred:.2g}" in text
    # the same seed gives the same numbers
    again = analyze(problem, results, samples=30, seed=0, progress=False)
    assert again["sets"]["random"]["blocks"] == r["sets"]["random"]["blocks"]

    # with a steps.csv: the structured rows are the closed-loop set, the autodiff rows a second one
    ds = dataset_mod.load(art.data_path)
    from snocp.runs.folders import new_run

    with new_run(results, problem.name, "solve") as run_dir:  # a solve run's steps.csv
        _write_steps(
            run_dir / "steps.csv", problem, ds.x[:50], ds.u[:50], lambda k: "structured" if k < 35 else "autodiff"
        )
    r = analyze(problem, results, samples=20, seed=1, progress=False)
    cl = r["sets"]["closed_loop"]
    assert not cl["skipped"] and cl["count"] == 20 and any("35 structured-mode" in n for n in cl["notes"])
    assert r["sets"]["closed_loop_autodiff"]["count"] == 15
    _all_stats_finite(cl)
    assert "closed_loop" in tables.table(r)


def test_trained_arm_derivatives_beat_misplaced_ones(small_arm):
    """On the trained small arm, the learned derivatives are oriented like the truth.

    The small model is too coarse for its full A to be accurate, but the kinematic rows
    (d theta_i / dt = theta_i_dot) and the torque rows of B are learned: a transposed A or a B
    shifted onto the wrong rows is far worse.
    """
    problem, art, _ = small_arm
    ds = dataset_mod.load(art.data_path)
    idx = np.random.default_rng(0).choice(ds.samples, 40, replace=False)
    c = comparison.compare(problem, art.export_dir, ds.x[idx], ds.u[idx])
    T = c["J"]["truth"]
    kin, dyn = [0, 2], [1, 3]
    for src in metrics.SOURCES:
        A, B = c["J"][src]["A"], c["J"][src]["B"]
        good = np.median(metrics.rel_error(A[:, kin], T["A"][:, kin]))
        transposed = np.median(metrics.rel_error(A.transpose(0, 2, 1)[:, kin], T["A"][:, kin]))
        assert good < 0.6 and good < 0.5 * transposed, (src, good, transposed)
        good_b = np.median(metrics.rel_error(B[:, dyn], T["B"][:, dyn]))
        shifted = np.median(metrics.rel_error(B[:, kin], T["B"][:, dyn]))
        assert good_b < 0.75 * shifted, (src, good_b, shifted)
    # the per-sample errors are those of A from AB.casadi against the truth, state by state
    AB = export.load_function(art.export_dir / "AB.casadi")
    A0, B0 = (np.array(m) for m in AB(ds.x[idx[0]], ds.u[idx[0]]))
    At, Bt = truth.true_jacobians(problem, ds.x[idx[0]], ds.u[idx[0]])
    assert c["rel"]["structured"]["A"][0] == pytest.approx(np.linalg.norm(A0 - At) / np.linalg.norm(At), rel=1e-9)
    assert c["rel"]["structured"]["B"][0] == pytest.approx(np.linalg.norm(B0 - Bt) / np.linalg.norm(Bt), rel=1e-9)


@pytest.mark.parametrize("problem_file", ["arm_reach.yaml", "cartpole_swingup.yaml", "mountain_car.yaml"])
def test_secant_split_reproduces_the_vector_field(problem_file):
    problem = load_problem(ROOT / "problems" / problem_file)
    xo = np.array(problem.model.state_offset or [0.0] * problem.nx)
    rng = np.random.default_rng(2)
    lo, hi = np.array(problem.ocp.x_lower), np.array(problem.ocp.x_upper)
    x = rng.uniform(np.maximum(lo, -3), np.minimum(hi, 3), size=(4, problem.nx))
    u = rng.uniform(problem.ocp.u_lower, problem.ocp.u_upper, size=(4, problem.nu))
    A, B = truth.secant_jacobians(problem, x, u, xo)
    lhs = np.einsum("kij,kj->ki", A, x - xo) + np.einsum("kij,kj->ki", B, u)
    rhs = truth.true_vector_field(problem, x, u) - truth.true_vector_field(problem, xo, np.zeros(problem.nu))
    np.testing.assert_allclose(lhs, rhs, rtol=1e-5, atol=1e-6 * np.abs(rhs).max())


def test_cartpole_secant_is_the_gravity_secant_through_upright():
    from snocp.plants.envs.cartpole_swingup import GRAVITY, LENGTH

    problem = load_problem(ROOT / "problems" / "cartpole_swingup.yaml")
    xo = np.array([0.0, 0.0, math.pi, 0.0])
    for theta in (0.0, 1.0, 2.5, math.pi + 0.3):
        A, _ = truth.secant_jacobians(problem, [0.0, 0.0, theta, 0.0], [0.0], xo)
        expected = -GRAVITY / LENGTH * (math.sin(theta) - math.sin(math.pi)) / (theta - math.pi)
        assert A[3, 2] == pytest.approx(expected, rel=1e-8)


# ----------------------------------------------------------------------------- plants without dynamics
def _cartpole_config(env_id: str, starts: bool) -> dict:
    """A tiny cart-pole problem (a few seconds of data and training) on ``env_id``."""
    import yaml

    cfg = yaml.safe_load((ROOT / "problems" / "cartpole_swingup.yaml").read_text())
    cfg["name"] = env_id.split("/")[-1]
    cfg["env"]["id"] = env_id
    cfg["data"].update(trajectories=12, max_steps=40)
    cfg["model"]["hidden"] = [16]
    cfg["train"].update(epochs=3, batch_size=64)
    cfg["ocp"]["horizon"] = 5
    cfg["evaluation"]["episodes"] = 1
    if not starts:
        for section in ("data", "evaluation"):
            cfg[section].pop("start_low")
            cfg[section].pop("start_high")
    return cfg


def test_analyze_without_dynamics_falls_back_to_finite_differences_of_the_simulator(tmp_path):
    from snocp.plants.plant import Plant
    from snocp.plants.registry import register_plant
    from snocp.problem import problem_from_dict

    register_plant(
        Plant(
            id="test/CartPoleNoDyn-v0",
            entry_point="snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv",
            dt_kwarg="dt",
            state_setter=True,
        )
    )
    problem = problem_from_dict(_cartpole_config("test/CartPoleNoDyn-v0", starts=True), "nodyn.yaml", tmp_path)
    assert problem.plant.plant.can_set_state and not problem.plant.plant.has_dynamics
    with pytest.raises(ValueError, match="no true dynamics"):
        truth.true_jacobians(problem, np.zeros(4), np.zeros(1))

    r = analyze(problem, tmp_path / "results", samples=6, seed=0, progress=False)
    assert "no true dynamics" in r["truth"] and "finite differences" in r["truth"]
    text = tables.table(r)
    assert f"truth: {r['truth']}" in text
    for name in ("random", "data"):
        s = r["sets"][name]
        assert not s["skipped"] and s["count"] == 6
        _all_stats_finite(s)
        for blk in metrics.BLOCKS:  # the plant step is the truth itself
            assert s["blocks"][blk]["plant_step"]["rel_error"]["median"] == 0.0
            assert s["blocks"][blk]["autodiff_vs_plant_step"] == s["blocks"][blk]["autodiff"]
    assert r["sets"]["data"]["replay_max_abs_error"] < 1e-5  # the simulator replays its own data
    assert (tmp_path / "results" / problem.name / "latest-analyze" / "jacobians.png").exists()

    # the finite-difference truth is the real cart-pole's CasADi plant step at the same states
    real = load_problem(ROOT / "problems" / "cartpole_swingup.yaml")
    x = np.array([[0.1, -0.3, 2.0, 1.0], [0.0, 0.5, -1.0, -2.0]])
    u = np.array([[2.0], [-4.0]])
    A, B, g = truth.plant_step(problem, x, u)
    Ar, Br, gr = truth.plant_step(real, x, u)
    np.testing.assert_allclose(A, Ar, atol=1e-6 * np.abs(Ar).max())
    np.testing.assert_allclose(B, Br, atol=1e-6 * np.abs(Br).max())
    np.testing.assert_allclose(g, gr, atol=1e-12)


def test_analyze_without_dynamics_or_state_setter_checks_the_model_against_data(tmp_path, capsys):
    """No truth (a bare gymnasium id): analyze still gives a verdict, from the one-step fit on the
    training data and on the solve run's transitions, and A, B against the model's own Jacobian;
    it says what is not checked and what to register for it."""
    from snocp import cli
    from snocp.plants.plant import Plant
    from snocp.plants.registry import register_plant
    from snocp.problem import problem_from_dict
    from snocp.runs.solve import solve

    register_plant(
        Plant(
            id="test/CartPoleBare-v0",
            entry_point="snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv",
            dt_kwarg="dt",
        )
    )
    problem = problem_from_dict(_cartpole_config("test/CartPoleBare-v0", starts=False), "bare.yaml", tmp_path)
    results = tmp_path / "results"
    r = analyze(problem, results, samples=8, progress=False)
    assert r["model_only"] and "neither true dynamics nor a state setter" in r["truth"]
    data = r["sets"]["data"]
    assert data["count"] == 8 and np.isfinite(data["prediction"]["rel_error"]["median"])
    for b in metrics.BLOCKS:
        assert np.isfinite(data["blocks"][b]["structured_vs_autodiff"]["rel_error"]["median"])
    assert r["sets"]["closed_loop"]["skipped"]
    text = tables.table(r)
    for part in ("not checked", "vector_field", "state_setter", "verdict", "the fit is", "run `snocp solve` first"):
        assert part in text, part
    assert (results / problem.name / "latest-analyze" / "jacobians.png").exists()

    # after a solve run, its transitions are the closed-loop set: the plant's own quotients
    solve(problem, results, episodes=1, modes=("structured",), progress=False)
    x, u, xdot, _ = sets.transitions(problem, results)
    m = json.loads((results / problem.name / "latest-solve" / "metrics.json").read_text())
    assert len(x) == m["modes"]["structured"]["steps"] - 1 > 0  # every consecutive pair of the episode
    real = load_problem(ROOT / "problems" / "cartpole_swingup.yaml")  # the same cart-pole, with dynamics
    np.testing.assert_allclose(xdot[:5], truth.plant_step(real, x[:5], u[:5])[2], rtol=1e-4, atol=1e-4)
    r = analyze(problem, results, samples=8, progress=False)
    assert not r["sets"]["closed_loop"]["skipped"] and r["sets"]["closed_loop"]["count"] == 8
    assert "on the states the structured controller visited" in tables.table(r)

    # the CLI: an id only named by its entry point gets the defaults (no dynamics, no state setter)
    import yaml

    cfg = _cartpole_config("test/CartPoleUnregistered-v0", starts=False)
    cfg["env"]["entry_point"] = "snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv"
    cfg["env"]["kwargs"] = {}
    del cfg["env"]["dt"]  # the env declares its own (env.unwrapped.dt)
    path = tmp_path / "unregistered.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert cli.main(["analyze", str(path), "--results-dir", str(results), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "model check:" in out and "verdict" in out and "Traceback" not in out
