"""``ocp.Q_terminal: lqr``: the terminal weight as the LQR cost-to-go of the learned model at the goal
(snocp.problem.cost.lqr_terminal_weight, snocp.control.factory.terminal_weight), validated in the problem file."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from snocp.problem import ConfigError, problem_from_dict
from snocp.problem.cost import Cost, lqr_terminal_weight
from tests.test_cost import _arm_doc


def _riccati_fixed_point(A, B, Q, R, steps=20000):
    """The finite-horizon Riccati recursion run until it stops moving: the reference P."""
    P = Q.copy()
    for _ in range(steps):
        BtP = B.T @ P
        P_next = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + BtP @ B, BtP @ A)
        if np.max(np.abs(P_next - P)) < 1e-13 * max(1.0, np.max(np.abs(P))):
            return P_next
        P = P_next
    raise AssertionError("the recursion did not settle")


def test_the_weight_is_the_riccati_fixed_point_and_its_gain_stabilizes():
    dt = 0.05
    rng = np.random.default_rng(0)
    # Two coupled damped masses (positions undamped: marginally stable open loop), one force each.
    Ac = np.zeros((4, 4))
    Ac[0, 1] = Ac[2, 3] = 1.0
    Ac[1::2, 1::2] = -np.array([[2.0, -0.5], [-0.5, 1.0]])
    A = np.eye(4) + dt * Ac
    B = dt * np.array([[0, 0], [1.0, 0], [0, 0], [0.3, 1.0]])
    Q, R = np.array([10.0, 0.5, 10.0, 0.5]), np.array([0.01, 0.03])
    P = lqr_terminal_weight(A, B, Q, R)
    np.testing.assert_allclose(P, _riccati_fixed_point(A, B, np.diag(Q), np.diag(R)), rtol=1e-8)
    assert np.allclose(P, P.T) and np.min(np.linalg.eigvalsh(P)) > 0
    K = np.linalg.solve(np.diag(R) + B.T @ P @ B, B.T @ P @ A)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0
    # A random stabilizable pair with full matrices.
    A2, B2 = np.eye(3) + 0.1 * rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    Q2 = np.eye(3) + 0.1 * np.ones((3, 3))
    np.testing.assert_allclose(
        lqr_terminal_weight(A2, B2, Q2, np.eye(2)), _riccati_fixed_point(A2, B2, Q2, np.eye(2)), rtol=1e-8
    )


def test_an_unstabilizable_pair_and_a_zero_R_are_refused():
    A = np.diag([1.1, 1.0])  # the first mode grows and no input reaches it
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="no stabilizing solution"):
        lqr_terminal_weight(A, B, [1.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="needs R > 0"):
        lqr_terminal_weight(np.eye(2), np.eye(2), [1.0, 1.0], [1.0, 0.0])


def test_the_quadratic_cost_takes_a_full_terminal_matrix():
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    c = Cost.quadratic((1.0, 1.0), (0.1,), P)
    x, g = np.array([0.3, -0.2]), np.array([0.1, 0.1])
    e = x - g
    assert float(c.terminal(x, g)) == pytest.approx(e @ P @ e)
    assert c.quadratic_form


def test_the_field_is_validated(tmp_path):
    doc = _arm_doc()
    doc["ocp"]["Q_terminal"] = "lqr"
    problem = problem_from_dict(doc, "p.yaml", tmp_path)
    assert problem.ocp.Q_terminal == "lqr"
    for value, message in (
        ("LQR", "expected a list of 4 numbers >= 0 or 'lqr', got 'LQR'"),
        (3.0, "expected a non-empty list of numbers"),
    ):
        bad = copy.deepcopy(doc)
        bad["ocp"]["Q_terminal"] = value
        with pytest.raises(ConfigError, match=f"p.yaml: ocp.Q_terminal: {message}"):
            problem_from_dict(bad, "p.yaml", tmp_path)
    bad = copy.deepcopy(doc)
    bad["ocp"]["R"] = [0.0] + bad["ocp"]["R"][1:]
    with pytest.raises(ConfigError, match="p.yaml: ocp.Q_terminal: lqr needs every entry of ocp.R > 0"):
        problem_from_dict(bad, "p.yaml", tmp_path)
    (tmp_path / "mycost.py").write_text("def stage(x, u, goal):\n    return x[0] ** 2\n")
    bad = copy.deepcopy(doc)
    bad["ocp"]["stage_cost"] = "mycost.py:stage"
    with pytest.raises(ConfigError, match="p.yaml: ocp.Q_terminal: lqr needs the built-in cost"):
        problem_from_dict(bad, "p.yaml", tmp_path)


def test_the_weight_comes_from_the_trained_model_and_every_mode_shares_it(small_arm):
    from snocp.control.factory import make_mpc, ocp_spec, terminal_weight
    from snocp.model import export
    from snocp.runs.controller import controller_for

    problem, artifacts, _ = small_arm
    lqr = replace(problem, ocp=replace(problem.ocp, Q_terminal="lqr"))
    with pytest.raises(ValueError, match="ocp.Q_terminal: lqr is computed from the trained model"):
        ocp_spec(lqr)
    P = terminal_weight(lqr, artifacts.export_dir)
    # The model's own linearisation at the goal, independently: P solves its Riccati equation.
    f = export.tangent_function(export.load_function(artifacts.export_dir / export.FUNCTION_FILES["autodiff"]))
    _, Ac, Bc = (np.array(v) for v in f(np.array(problem.task.goal_state), np.zeros(problem.nu)))
    dt = problem.env.dt
    A, B = np.eye(problem.nx) + dt * Ac, dt * Bc
    np.testing.assert_allclose(P, _riccati_fixed_point(A, B, np.diag(problem.ocp.Q), np.diag(problem.ocp.R)), rtol=1e-6)
    assert not np.allclose(P, np.diag(problem.ocp.Q_terminal))
    specs = {m: make_mpc(lqr, artifacts.export_dir, m).spec for m in ("structured", "autodiff_sqp", "autodiff")}
    x, g = np.array([0.3, -0.2, 0.1, 0.4]), np.array(problem.task.goal_state, float)
    for spec in specs.values():
        np.testing.assert_allclose(spec.Q_terminal, P)
        assert float(spec.objective.terminal(x, g)) == pytest.approx((x - g) @ P @ (x - g))
    controller = controller_for(lqr, artifacts, "structured")
    controller.reset()
    u = controller(np.array([0.2, 0.0, -0.3, 0.0]))
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.array(problem.ocp.u_upper) + 1e-6)


def test_mppi_takes_the_full_terminal_matrix():
    pytest.importorskip("pytorch_mppi")
    from snocp.control.mppi import _torch_quadratic
    from snocp.control.ocp import OCPSpec

    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    sp = OCPSpec(
        nx=2,
        nu=1,
        horizon=5,
        dt=0.1,
        Q=(1.0, 2.0),
        R=(0.5,),
        Q_terminal=P,
        x_lower=(-np.inf, -np.inf),
        x_upper=(np.inf, np.inf),
        u_lower=(-1,),
        u_upper=(1,),
        cost=Cost.quadratic((1.0, 2.0), (0.5,), P),
    )
    assert _torch_quadratic(sp) is not None  # it checks itself against the CasADi cost
