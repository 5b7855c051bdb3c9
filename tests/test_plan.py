"""``ocp.plan``: a per-node reference in the cost, the OCP and the QP, and the MPC that plans the
whole episode at its first step and then tracks that plan (snocp.control.mpc, snocp.control.factory.plan_problem)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from snocp.control.factory import make_mpc, plan_problem
from snocp.control.mpc import MPCController
from snocp.control.ocp import MultipleShootingOCP, OCPSpec, Plan
from snocp.control.qp import StageQP
from snocp.problem import PlanConfig
from snocp.problem.cost import Cost
from snocp.runs.controller import Controller, goal_state
from snocp.runs.episode import run_episode
from snocp.runs.report import mode_metrics


def _spec(horizon: int = 10) -> OCPSpec:
    return OCPSpec(
        nx=4,
        nu=2,
        horizon=horizon,
        dt=0.05,
        Q=(10, 0.5, 10, 0.5),
        R=(0.1, 0.1),
        Q_terminal=(100, 10, 100, 10),
        x_lower=(-2.9, -8, -2.9, -8),
        x_upper=(2.9, 8, 2.9, 8),
        u_lower=(-1.5, -1.5),
        u_upper=(1.5, 1.5),
        ipopt={"tol": 1e-10},
    )


def _double_integrators(spec: OCPSpec) -> tuple[np.ndarray, np.ndarray]:
    """A, B at every node of two double integrators x = (p1, v1, p2, v2): f = A x + B u, exactly."""
    N, nx, nu = spec.horizon, spec.nx, spec.nu
    A = np.zeros((N, nx, nx))
    A[:, 0, 1] = A[:, 2, 3] = 1.0
    B = np.zeros((N, nx, nu))
    B[:, 1, 0] = B[:, 3, 1] = 1.0
    return A, B


def test_a_reference_gives_each_node_its_own_goal():
    """J with a reference (nx, N+1) is the sum of each node's cost at its own goal; one goal (nx,)
    is the reference that repeats it."""
    rng = np.random.default_rng(0)
    cost = Cost.quadratic((1.0, 2.0, 3.0), (0.5,), (10.0, 20.0, 30.0))
    N = 6
    X, U, ref = rng.normal(size=(3, N + 1)), rng.normal(size=(1, N)), rng.normal(size=(3, N + 1))
    by_node = sum(float(cost.stage(X[:, k], U[:, k], ref[:, k])) for k in range(N)) + float(
        cost.terminal(X[:, N], ref[:, N])
    )
    assert np.isclose(cost.trajectory(X, U, ref), by_node, rtol=1e-12)
    goal = ref[:, 2]
    assert np.isclose(
        cost.trajectory(X, U, goal), cost.trajectory(X, U, np.tile(goal[:, None], (1, N + 1))), rtol=1e-12
    )
    assert not np.isclose(cost.trajectory(X, U, ref), cost.trajectory(X, U, goal))


def test_hpipm_and_ipopt_track_the_same_reference():
    """The LTV QP on a moving reference: HPIPM and IPOPT agree, and the plan follows the reference,
    not its last column."""
    spec = _spec()
    ref_ocp, qp = MultipleShootingOCP(spec, None), StageQP(spec)
    N, nx = spec.horizon, spec.nx
    A, B = _double_integrators(spec)
    x0 = np.zeros(nx)
    t = np.arange(N + 1) * spec.dt
    ref = np.vstack([0.5 * t, np.full(N + 1, 0.5), -0.5 * t, np.full(N + 1, -0.5)])  # a ramp at 0.5 per s
    guess = ref_ocp.initial_plan(x0)
    F = np.einsum("kij,jk->ik", A, guess.X[:, :N])
    lin = (guess.X[:, :N], guess.U, F, A, B)
    a, b = ref_ocp.solve(x0, ref, guess, lin), qp.solve(x0, ref, guess, lin)
    assert a.status == "Solve_Succeeded" and b.success
    assert np.allclose(a.plan.X, b.plan.X, atol=1e-4) and np.isclose(a.cost, b.cost, rtol=1e-4)
    assert np.isclose(b.cost, ref_ocp.cost(b.plan, ref), rtol=1e-6)
    end = qp.solve(x0, ref[:, -1], guess, lin)  # the ramp's end as one goal for every node
    mid = N // 2
    assert abs(b.plan.X[0, mid] - ref[0, mid]) < abs(end.plan.X[0, mid] - ref[0, mid])


def test_the_target_window_moves_with_the_step_and_ends_on_the_goal():
    spec = _spec(horizon=3)
    mpc = MPCController(spec)
    goal = np.array([9.0, 0.0, -9.0, 0.0])
    ref = np.arange(4 * 5, dtype=float).reshape(4, 5)  # 5 steps of reference
    mpc.reset(goal)
    assert np.array_equal(mpc.target(), goal)
    mpc.reset(goal, reference=ref)
    assert np.array_equal(mpc.target(), ref[:, :4])
    mpc.memory.records = [None] * 3  # step 3: columns 3, 4, then the goal
    assert np.array_equal(mpc.target(), np.hstack([ref[:, 3:5], goal[:, None], goal[:, None]]))
    mpc.reset(goal)
    assert mpc.reference is None
    with pytest.raises(ValueError, match="reference: expected shape"):
        mpc.reset(goal, reference=np.zeros((3, 5)))


def test_the_mpc_plans_the_episode_then_tracks_the_plan(small_arm):
    """With ocp.plan the first step solves the whole episode (plan_problem: its horizon, weights
    and iterations), the plan becomes the reference and the first step's guess, the first
    record counts its iterations, and the next episode plans anew."""
    problem, art, _ = small_arm
    steps = problem.evaluation.steps
    p = replace(
        problem, ocp=replace(problem.ocp, plan=PlanConfig(iterations=15, Q=tuple(1e-3 * np.array(problem.ocp.Q))))
    )
    pp = plan_problem(p)
    assert pp.ocp.horizon == steps and pp.ocp.plan is None and pp.structured.first_iterations == 15
    assert pp.ocp.Q == tuple(1e-3 * np.array(problem.ocp.Q)) and pp.ocp.R == problem.ocp.R
    assert pp.ocp.u_lower == problem.ocp.u_lower and pp.ocp.u_upper == problem.ocp.u_upper
    lo, hi = np.array(problem.ocp.u_lower), np.array(problem.ocp.u_upper)
    shifted = replace(p, ocp=replace(p.ocp, u_lower=tuple(lo + 1.0), u_upper=tuple(hi + 1.0)))
    narrow = plan_problem(replace(shifted, ocp=replace(shifted.ocp, plan=PlanConfig(control_scale=0.5))))
    mid, half = (lo + hi) / 2 + 1.0, (hi - lo) / 2
    assert np.allclose(narrow.ocp.u_lower, mid - 0.5 * half) and np.allclose(narrow.ocp.u_upper, mid + 0.5 * half)
    ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
    assert ctrl.mpc.planner is not None and ctrl.mpc.planner.steps == steps
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    e = run_episode(p, ctrl, 0, x0, goal, seed=0)
    assert ctrl.mpc.planner.last.spec.horizon == steps
    plan = ctrl.mpc.planner.last.memory.plan
    assert plan.X.shape == (4, steps + 1) and np.allclose(plan.X[:, 0], x0)
    assert np.array_equal(ctrl.mpc.reference[:, : steps + 1], plan.X)
    assert np.array_equal(ctrl.mpc.reference[:, -1], e.goal)
    planner_iterations = ctrl.mpc.planner.last.records[0].iterations
    assert planner_iterations > 0 and e.records[0].iterations > planner_iterations
    # The closed loop keeps nearer the plan than the same MPC heading for the goal alone.
    plain = Controller(problem, make_mpc(problem, art.export_dir, "structured"), "structured")
    assert plain.mpc.planner is None
    alone = run_episode(problem, plain, 0, x0, goal, seed=0)
    off = lambda ep: np.abs(ep.X - plan.X.T[: len(ep.X)]).mean()
    assert off(e) < 0.8 * off(alone)
    first_reference = ctrl.mpc.reference.copy()
    run_episode(p, ctrl, 1, x0, np.array([0.3, -0.3]), seed=1)
    assert not np.allclose(ctrl.mpc.reference[:, -1], first_reference[:, -1])


def test_replanning_plans_the_rest_of_the_episode_from_the_measured_state(small_arm):
    """replan_every K: plans at steps 0, K, 2K, ... while at least the OCP's horizon remains, each
    over the steps left and from the measured state; the reference from there on is the new plan."""
    problem, art, _ = small_arm
    steps = problem.evaluation.steps  # 30
    p = replace(problem, ocp=replace(problem.ocp, plan=PlanConfig(iterations=10, replan_every=10)))
    ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
    e = run_episode(p, ctrl, 0, np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4]), seed=0)
    planner = ctrl.mpc.planner
    assert [t for t in range(steps) if planner.due(t)] == [0, 10]  # at 20 only 10 < 12 steps remain
    assert sorted(planner._planners) == [steps - 10, steps]
    last = planner.last.memory.plan  # the plan made at step 10
    assert last.X.shape == (4, steps - 10 + 1)
    assert np.allclose(last.X[:, 0], e.X[10])
    assert np.array_equal(ctrl.mpc.reference[:, 10 : steps + 1], last.X)
    assert np.array_equal(ctrl.mpc.episode_plan.U[:, 10:], last.U)
    assert e.records[10].iterations > e.records[11].iterations  # step 10's record counts the plan


def test_a_plan_records_whether_it_converged(small_arm):
    """The record of a planning step says whether the plan's SQP reached its step tolerance or
    spent its iteration budget first (the last QP's status says neither); the metrics count them."""
    problem, art, _ = small_arm
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    outcomes = {}
    for iterations in (1, 200):
        p = replace(problem, ocp=replace(problem.ocp, plan=PlanConfig(iterations=iterations)))
        ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
        e = run_episode(p, ctrl, 0, x0, goal, seed=0)
        assert all(r.plan is None for r in e.records[1:])
        assert e.records[0].status == "Solve_Succeeded"
        outcomes[iterations] = (e.records[0].plan, ctrl.mpc.planner.last.records[0].solves, mode_metrics([e]))
    assert outcomes[1][0] == "not_converged" and outcomes[1][1] == 1
    assert outcomes[200][0] == "converged" and 1 < outcomes[200][1] < 200
    assert outcomes[1][2]["plans"] == {"not_converged": 1} and outcomes[200][2]["plans"] == {"converged": 1}
    plain = run_episode(
        problem, Controller(problem, make_mpc(problem, art.export_dir, "structured"), "structured"), 0, x0, goal, 0
    )
    assert "plans" not in mode_metrics([plain]) and all(r.plan is None for r in plain.records)


def test_a_control_reference_costs_each_control_its_deviation_from_the_plan():
    """A reference of nx + nu rows: the stage cost is l(x_k, u_k - u_ref_k, goal_k); zero control
    rows are the reference of nx rows; the OCP's and the QP's objective take it so."""
    rng = np.random.default_rng(1)
    cost = Cost.quadratic((1.0, 2.0, 3.0), (0.5,), (10.0, 20.0, 30.0))
    N = 5
    X, U, ref, U_ref = (
        rng.normal(size=(3, N + 1)),
        rng.normal(size=(1, N)),
        rng.normal(size=(3, N + 1)),
        rng.normal(size=(1, N + 1)),
    )
    by_node = sum(float(cost.stage(X[:, k], U[:, k] - U_ref[:, k], ref[:, k])) for k in range(N)) + float(
        cost.terminal(X[:, N], ref[:, N])
    )
    assert np.isclose(cost.trajectory(X, U, np.vstack([ref, U_ref])), by_node, rtol=1e-12)
    assert cost.trajectory(X, U, np.vstack([ref, 0 * U_ref])) == cost.trajectory(X, U, ref)
    spec = _spec(horizon=N)
    plan_X, plan_U = rng.normal(size=(4, N + 1)), rng.normal(size=(2, N))
    goals, controls = rng.normal(size=(4, N + 1)), rng.normal(size=(2, N + 1))
    ocp = MultipleShootingOCP(spec, None)
    expected = spec.objective.trajectory(plan_X, plan_U - controls[:, :N], goals)
    assert np.isclose(ocp.cost(Plan(plan_X, plan_U), np.vstack([goals, controls])), expected, rtol=1e-12)
    assert np.isclose(
        ocp.cost(Plan(plan_X, plan_U), goals), spec.objective.trajectory(plan_X, plan_U, goals), rtol=1e-12
    )


def test_hpipm_and_ipopt_track_a_control_reference():
    """With the control rows the LTV QP's controls follow u_ref (HPIPM and IPOPT alike): a
    double integrator whose state costs almost nothing applies the control reference, a push
    (without the rows it holds still)."""
    spec = replace(_spec(), Q=(1e-8,) * 4, Q_terminal=(1e-8,) * 4)
    ocp, qp = MultipleShootingOCP(spec, None), StageQP(spec)
    N, nx = spec.horizon, spec.nx
    A, B = _double_integrators(spec)
    x0 = np.zeros(nx)
    guess = ocp.initial_plan(x0)
    lin = (guess.X[:, :N], guess.U, np.zeros((nx, N)), A, B)
    push = np.vstack([np.zeros((nx, N + 1)), np.full((1, N + 1), 1.0), np.full((1, N + 1), -1.0)])
    a, b = ocp.solve(x0, push, guess, lin), qp.solve(x0, push, guess, lin)
    assert a.status == "Solve_Succeeded" and b.success
    assert np.allclose(a.plan.U, b.plan.U, atol=1e-4) and np.isclose(a.cost, b.cost, rtol=1e-4)
    assert np.allclose(b.plan.U[0], 1.0, atol=1e-3) and np.allclose(b.plan.U[1], -1.0, atol=1e-3)
    still = qp.solve(x0, np.zeros(nx), guess, lin)
    assert np.allclose(still.plan.U, 0.0, atol=1e-6)


def test_the_target_carries_the_plans_controls_and_zeros_beyond_its_end():
    spec = _spec(horizon=3)
    mpc = MPCController(spec)
    goal = np.array([9.0, 0.0, -9.0, 0.0])
    ref = np.arange(4 * 5, dtype=float).reshape(4, 5)
    U = 100 + np.arange(2 * 4, dtype=float).reshape(2, 4)  # 4 steps of planned controls
    mpc.reset(goal, reference=ref)
    mpc.control_reference = U
    mpc.memory.records = [None] * 2  # step 2: nodes 2, 3, 4, 5
    target = mpc.target()
    assert target.shape == (6, 4)
    assert np.array_equal(target[:4], np.hstack([ref[:, 2:5], goal[:, None]]))
    assert np.array_equal(target[4:], np.hstack([U[:, 2:4], np.zeros((2, 2))]))
    mpc.reset(goal, reference=ref)
    assert mpc.control_reference is None and mpc.target().shape == (4, 4)


def test_track_controls_feeds_the_plans_controls_forward(small_arm):
    """plan.track_controls: the tracker's control reference is the episode's plan (its U). At the
    plan's start its own model's plan is then a zero-cost optimum of the tracker, so the first
    control is the plan's; costing u itself (the default), the tracker pulls it toward zero."""
    problem, art, _ = small_arm
    x0 = np.array([0.6, 0.0, -0.6, 0.0])
    goal = goal_state(problem, [-0.2, 0.4])
    first = {}
    for track in (False, True):
        p = replace(problem, ocp=replace(problem.ocp, plan=PlanConfig(iterations=15, track_controls=track)))
        mpc = make_mpc(p, art.export_dir, "structured")
        assert mpc.planner.track_controls is track
        mpc.reset(goal)
        u = mpc(x0)
        plan = mpc.planner.last.memory.plan
        assert (mpc.control_reference is mpc.episode_plan.U) if track else mpc.control_reference is None
        if track:
            assert np.array_equal(mpc.target()[4:, :-1], plan.U[:, 1 : p.ocp.horizon + 1])  # step 1's window
        first[track] = np.abs(u - plan.U[:, 0]).max()
    assert first[True] < 1e-4 and first[False] > 100 * first[True]  # measured: 1.4e-6 and 0.012
