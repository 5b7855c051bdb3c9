"""The OCP reproduces known answers: the discrete LQR gain on a linear system."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from snocp.control.mpc import NLPController
from snocp.control.ocp import MultipleShootingOCP, OCPSpec
from snocp.control.sqp import SQPController, SQPOptions

Ac = np.array([[0.0, 1.0], [-2.0, -0.3]])
Bc = np.array([[0.0], [1.0]])
DT = 0.1
Q, R = np.diag([3.0, 0.5]), np.diag([0.2])


def dare(Ad, Bd, Q, R, iters=5000):
    P = Q.copy()
    for _ in range(iters):
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ K)
    return P, K


def linear_functions():
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.mtimes(ca.DM(Ac), x) + ca.mtimes(ca.DM(Bc), u)])
    AB = ca.Function("AB", [x, u], [ca.DM(Ac), ca.DM(Bc)])
    return f, AB


def spec(horizon=15, u_bound=1e3):
    # The cost sums x'Qx + u'Ru per interval with no dt factor, so the discrete LQR uses Q, R as they are.
    return OCPSpec(
        nx=2,
        nu=1,
        horizon=horizon,
        dt=DT,
        Q=tuple(np.diag(Q)),
        R=tuple(np.diag(R)),
        Q_terminal=(1.0, 1.0),
        x_lower=(-1e3, -1e3),
        x_upper=(1e3, 1e3),
        u_lower=(-u_bound,),
        u_upper=(u_bound,),
        ipopt={"tol": 1e-10},
    )


def test_dare_reference_is_stabilising():
    Ad, Bd = np.eye(2) + DT * Ac, DT * Bc
    _, K = dare(Ad, Bd, Q, R)
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1


@pytest.mark.parametrize("controller", ["nlp", "ltv"])
def test_first_control_is_the_lqr_gain(controller):
    """On a long horizon the finite-horizon answer is the infinite-horizon one: u0 = -K x0 (DARE)."""
    Ad, Bd = np.eye(2) + DT * Ac, DT * Bc
    _, K = dare(Ad, Bd, Q, R)
    f, AB = linear_functions()
    sp = spec(horizon=120)
    mpc = NLPController(sp, f) if controller == "nlp" else SQPController(sp, AB, SQPOptions(sqp_iterations=1))
    for x0 in (np.array([1.0, 0.0]), np.array([-0.3, 0.8])):
        mpc.reset(np.zeros(2))
        u0 = mpc(x0)
        assert np.allclose(u0, -K @ x0, atol=1e-6), (u0, -K @ x0)


def test_finite_horizon_matches_riccati_recursion():
    """Short horizon: the first control equals the backward Riccati recursion's, exactly."""
    Ad, Bd = np.eye(2) + DT * Ac, DT * Bc
    f, _ = linear_functions()
    sp = spec(horizon=5)
    P = np.diag(sp.Q_terminal)
    for _ in range(sp.horizon):
        K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ K)
    ocp = MultipleShootingOCP(sp, f)
    x0 = np.array([0.7, -0.4])
    res = ocp.solve(x0, np.zeros(2), ocp.initial_plan(x0))
    assert res.success
    assert np.allclose(res.plan.U[:, 0], -K @ x0, atol=1e-7)
    assert res.max_violation < 1e-9


def test_input_bounds_are_respected():
    f, _ = linear_functions()
    sp = spec(horizon=10, u_bound=0.05)
    ocp = MultipleShootingOCP(sp, f)
    x0 = np.array([2.0, 0.0])
    res = ocp.solve(x0, np.zeros(2), ocp.initial_plan(x0))
    assert res.success
    assert np.all(np.abs(res.plan.U) <= 0.05 + 1e-7)
    assert np.isclose(np.max(np.abs(res.plan.U)), 0.05, atol=1e-6)  # the bound is active


def test_shift_moves_plan_and_duals_by_one_node():
    f, _ = linear_functions()
    sp = spec(horizon=4)
    ocp = MultipleShootingOCP(sp, f)
    x0 = np.array([1.0, 0.0])
    plan = ocp.solve(x0, np.zeros(2), ocp.initial_plan(x0)).plan
    s = ocp.shift(plan)
    assert np.array_equal(s.X[:, :-1], plan.X[:, 1:]) and np.array_equal(s.X[:, -1], plan.X[:, -1])
    assert np.array_equal(s.U[:, :-1], plan.U[:, 1:])
    G, Gs = plan.lam_g.reshape(2, -1, order="F"), s.lam_g.reshape(2, -1, order="F")
    assert np.array_equal(Gs[:, 1:-1], G[:, 2:])


@pytest.mark.parametrize("controller", ["nlp", "ltv"])
def test_soft_state_bounds_keep_a_violated_start_feasible(controller):
    """From a start beyond the state box, hard bounds are infeasible; soft bounds solve and recover."""
    from dataclasses import replace

    f, AB = linear_functions()
    hard = replace(spec(horizon=10, u_bound=1.0), x_lower=(-0.5, -0.2), x_upper=(0.5, 0.2))
    soft = replace(hard, soft_bound_weight=100.0)
    x0 = np.array([0.0, 0.6])  # velocity beyond its bound 0.2
    ocp_hard, ocp_soft = MultipleShootingOCP(hard, f), MultipleShootingOCP(soft, f)
    assert not ocp_hard.solve(x0, np.zeros(2), ocp_hard.initial_plan(x0)).success
    res = ocp_soft.solve(x0, np.zeros(2), ocp_soft.initial_plan(x0))
    assert res.success and res.max_violation < 1e-8
    assert np.max(res.plan.X[1, 1:]) > 0.2  # the bound is exceeded at first ...
    assert np.all(np.abs(res.plan.X[1, -3:]) <= 0.2 + 1e-6)  # ... and restored
    sp = soft
    mpc = NLPController(sp, f) if controller == "nlp" else SQPController(sp, AB, SQPOptions(sqp_iterations=1))
    mpc.reset(np.zeros(2))
    u = mpc(x0)
    assert mpc.records[-1].status == "Solve_Succeeded" and np.all(np.isfinite(u))
    assert mpc.ocp.shift(mpc.memory.plan).S.shape == (2, 10)
