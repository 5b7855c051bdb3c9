"""Closed loop on the PyBullet arm with a small learned model, and the MPC's failure handling."""

from __future__ import annotations

import numpy as np
import pytest

from snocp.control.factory import make_mpc
from snocp.runs.controller import Controller
from snocp.runs.episode import run_episode


@pytest.mark.parametrize("mode", ["structured", "autodiff", "autodiff_sqp", "fd_sqp"])
def test_short_mpc_run_moves_toward_the_goal(small_arm, mode):
    problem, art, _ = small_arm
    ctrl = Controller(problem, make_mpc(problem, art.export_dir, mode), mode)
    x0 = np.array([0.6, 0.0, -0.6, 0.0])
    goal = np.array([-0.2, 0.4])
    ep = run_episode(problem, ctrl, 0, x0, goal, seed=0)
    start_err = np.linalg.norm(x0[[0, 2]] - goal)
    end_err = np.linalg.norm(ep.X[-1, [0, 2]] - goal)
    assert len(ep.records) == problem.evaluation.steps and not ep.terminated
    assert end_err < 0.25 * start_err, (mode, start_err, end_err)
    assert all(r.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") for r in ep.records)
    assert all(not r.fallback for r in ep.records)
    assert np.all(np.abs(ep.U) <= np.array(problem.ocp.u_upper) + 1e-9)


def test_injected_solver_failure_falls_back_to_the_shifted_plan(small_arm):
    problem, art, _ = small_arm
    mpc = make_mpc(problem, art.export_dir, "autodiff")
    ctrl = Controller(problem, mpc, "autodiff")
    ctrl.reset([0.3, -0.3])
    x = np.array([0.0, 0.0, 0.0, 0.0])
    ctrl(x)
    planned_next_u = mpc.memory.plan.U[:, 1].copy()
    mpc.fault_steps = {1, 2}
    u1 = ctrl(x)  # step 1: forced failure
    assert np.allclose(u1, planned_next_u, atol=1e-6)
    ctrl(x)
    u3 = ctrl(x)  # step 3: solves again
    recs = ctrl.records
    assert [r.fallback for r in recs] == [False, True, True, False]
    assert [r.status for r in recs][1:3] == ["Injected_Fault", "Injected_Fault"]
    assert mpc.consecutive_failures == 0 and np.all(np.isfinite(u3))


def test_repeated_failures_end_the_episode_as_failed(small_arm):
    problem, art, _ = small_arm
    mpc = make_mpc(problem, art.export_dir, "structured")
    mpc.fault_steps = set(range(5, 1000))
    ctrl = Controller(problem, mpc, "structured")
    ep = run_episode(problem, ctrl, 0, np.zeros(4), np.array([0.5, 0.5]), seed=0)
    assert ep.failed and not ep.success
    assert len(ep.records) == 5 + problem.evaluation.max_failed_solves


def test_nonfinite_model_output_is_a_failed_solve_not_a_crash(small_arm):
    """A linearisation with NaN (as a broken model would give) is caught before IPOPT."""
    problem, art, _ = small_arm
    mpc = make_mpc(problem, art.export_dir, "structured")
    ctrl = Controller(problem, mpc, "structured")
    ctrl.reset([0.2, 0.2])
    u = ctrl(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert np.all(np.isfinite(u))
    assert ctrl.records[-1].fallback


def test_load_controller_drives_a_plain_gymnasium_loop(small_arm, tmp_path):
    import gymnasium as gym

    import snocp
    from tests.conftest import small_arm_config, write_problem

    problem, _, results = small_arm
    path = write_problem(tmp_path / "arm_small.yaml", small_arm_config())
    ctrl = snocp.load_controller(path, mode="structured", results_dir=results, progress=False)
    assert ctrl.artifacts.built == []  # reuses what the fixture built
    assert ctrl.episode_steps == problem.evaluation.steps
    env = gym.make("snocp/TwoLinkArm-v0", dt=problem.env.dt)
    obs, _ = env.reset(options={"state": [0.5, 0.0, 0.5, 0.0]})
    ctrl.reset(goal=[0.0, 0.0])
    for _ in range(15):
        action = ctrl(obs)
        assert action.shape == (2,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.5)
        obs, _, terminated, truncated, _ = env.step(action)
        assert not terminated
    assert abs(obs[0]) + abs(obs[2]) < 0.6  # moved toward the goal from 1.0
    with pytest.raises(ValueError, match="goal: expected 2 values"):
        ctrl.reset(goal=[0.1])
    env.close()


def test_nan_from_the_network_falls_back_in_both_controllers(small_arm):
    """A model that outputs NaN (not a NaN state): SQP and NLP controllers fall back, no crash."""
    import casadi as ca

    from snocp.control.factory import ocp_spec
    from snocp.control.mpc import NLPController
    from snocp.control.sqp import SQPController

    problem, art, _ = small_arm
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 2)
    nan_AB = ca.Function("AB", [x, u], [ca.DM.nan(4, 4) * ca.sum1(x), ca.DM.nan(4, 2)])
    nan_f = ca.Function("f", [x, u], [ca.DM.nan(4, 1) * ca.sum1(x) + u[0]])
    for mpc in (SQPController(ocp_spec(problem), nan_AB), NLPController(ocp_spec(problem), nan_f)):
        mpc.reset(np.zeros(4))
        for _ in range(3):
            u_out = mpc(np.array([0.1, 0.0, 0.2, 0.0]))
            assert np.all(np.isfinite(u_out))
        assert all(r.fallback for r in mpc.records) and mpc.consecutive_failures == 3


def test_ltv_linearisation_is_the_per_node_AB(small_arm):
    """linearize() stacks A_k, B_k, f_k node by node (a state-dependent model, not constants)."""
    from snocp.control.factory import ocp_spec
    from snocp.control.ocp import Plan
    from snocp.control.sqp import SQPController
    from snocp.model import export

    problem, art, _ = small_arm
    AB = export.load_function(art.export_dir / "AB.casadi")
    f = export.load_function(art.export_dir / "dynamics_autodiff.casadi")
    spec = ocp_spec(problem)
    mpc = SQPController(spec, AB)
    rng = np.random.default_rng(3)
    N = spec.horizon
    plan = Plan(rng.uniform(-1, 1, (4, N + 1)), rng.uniform(-1, 1, (2, N)))
    X_bar, U_bar, F_bar, A, B = mpc.linearize(plan)
    for k in (0, 5, N - 1):
        A_k, B_k = (np.array(m) for m in AB(plan.X[:, k], plan.U[:, k]))
        assert np.allclose(A[k], A_k, atol=1e-12) and np.allclose(B[k], B_k, atol=1e-12)
        assert np.allclose(F_bar[:, k], np.array(f(plan.X[:, k], plan.U[:, k])).ravel(), atol=1e-10)
    assert not np.allclose(A[0], A[5])  # the nodes really differ


def test_tangent_linearisation_is_the_exact_jacobian(small_arm):
    """autodiff_sqp / fd_sqp linearise with df/dx, df/du (not the learned A, B): both agree
    with a numpy central difference of the network, and differ from A where the model is
    nonlinear in x."""
    from snocp.control.factory import ocp_spec
    from snocp.control.ocp import Plan
    from snocp.control.sqp import SQPController
    from snocp.model import export

    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / "dynamics_autodiff.casadi")
    AB = export.load_function(art.export_dir / "AB.casadi")
    spec = ocp_spec(problem)
    rng = np.random.default_rng(5)
    N = spec.horizon
    plan = Plan(rng.uniform(-1, 1, (4, N + 1)), rng.uniform(-1, 1, (2, N)))
    k, h = 7, 1e-6
    x_k, u_k = plan.X[:, k], plan.U[:, k]
    f_np = lambda x, u: np.array(f(x, u)).ravel()  # noqa: E731
    J_x = np.column_stack([(f_np(x_k + h * e, u_k) - f_np(x_k - h * e, u_k)) / (2 * h) for e in np.eye(4)])
    J_u = np.column_stack([(f_np(x_k, u_k + h * e) - f_np(x_k, u_k - h * e)) / (2 * h) for e in np.eye(2)])
    for name in ("dynamics_autodiff.casadi", "dynamics_fd.casadi"):
        mpc = SQPController(spec, export.tangent_function(export.load_function(art.export_dir / name)))
        _, _, F_bar, A, B = mpc.linearize(plan)
        assert np.allclose(F_bar[:, k], f_np(x_k, u_k), atol=1e-10)
        assert np.allclose(A[k], J_x, atol=1e-4) and np.allclose(B[k], J_u, atol=1e-4), name
    A_learned = np.array(AB(x_k, u_k)[0])
    assert np.max(np.abs(A_learned - J_x)) > 1e-2  # the structured A is not the tangent
