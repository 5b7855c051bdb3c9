"""The ``oracle_sqp`` mode: the structured section's SQP on the plant's true equations
(snocp.control.true_pass): its pass is the plant's one-step map with a close tangent, and its
closed loop reaches the goal on the arm."""

from __future__ import annotations

import numpy as np

from snocp.control.factory import make_mpc, true_dynamics
from snocp.control.sqp import SQPController
from snocp.control.true_pass import TruePass, expm
from snocp.model import export
from snocp.runs.controller import Controller
from snocp.runs.episode import run_episode


def test_expm_is_the_matrix_exponential():
    t = 2.5  # a rotation's generator: exp gives the rotation by t
    R = expm(np.array([[[0.0, -t], [t, 0.0]]]))[0]
    assert np.allclose(R, [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]], atol=1e-12)
    stiff = expm(np.array([[[-45.0]]]))[0, 0]  # a stiff mode over one step: decays, as the plant's
    assert np.isclose(stiff, np.exp(-45.0), rtol=1e-8, atol=0.0)
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 5, 5))  # exp(M) = exp(M/2)^2, batch by batch
    half = expm(M / 2)
    assert np.allclose(expm(M), half @ half, rtol=1e-10, atol=1e-12)
    assert np.allclose(expm(np.zeros((2, 3, 3))), np.eye(3))


def test_the_pass_is_the_one_step_map_with_a_close_tangent(small_arm):
    """f is the plant's one-step map exactly; A, B are within a few per cent of its exact tangent
    (CasADi's Jacobian of the map) at the median over states in half the OCP's state box and
    torques across its whole control box."""
    problem, _, _ = small_arm
    dt = problem.env.dt
    one_step = true_dynamics(problem, dt)
    tp = TruePass(one_step, true_dynamics(problem), dt)
    exact = export.tangent_function(one_step)
    rng = np.random.default_rng(1)
    o = problem.ocp
    K = 20
    X = rng.uniform(0.5 * np.array(o.x_lower), 0.5 * np.array(o.x_upper), size=(K, problem.nx)).T
    U = rng.uniform(o.u_lower, o.u_upper, size=(K, problem.nu)).T
    F, A, B = tp(X, U)
    nx, nu = problem.nx, problem.nu
    assert F.shape == (nx, K) and A.shape == (nx, K * nx) and B.shape == (nx, K * nu)
    errors = []
    for k in range(K):
        f0, A0, B0 = (np.asarray(v) for v in exact(X[:, k], U[:, k]))
        assert np.allclose(F[:, k], f0.ravel(), rtol=1e-12, atol=1e-12)
        Ak, Bk = A[:, k * nx : (k + 1) * nx], B[:, k * nu : (k + 1) * nu]
        errors.append((np.linalg.norm(Ak - A0) / np.linalg.norm(A0), np.linalg.norm(Bk - B0) / np.linalg.norm(B0)))
    median_A, median_B = np.median(errors, axis=0)
    assert median_A < 0.08 and median_B < 0.04


def test_the_mode_reaches_the_goal_on_the_true_equations(small_arm):
    problem, art, _ = small_arm
    mpc = make_mpc(problem, art.export_dir, "oracle_sqp")
    assert isinstance(mpc, SQPController)
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    e = run_episode(problem, Controller(problem, mpc, "oracle_sqp"), 0, x0, goal, seed=0)
    assert e.success and e.final_error < 0.05
