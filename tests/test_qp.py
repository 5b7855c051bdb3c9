"""The LTV QP in HPIPM (snocp.control.qp) against the same QP in IPOPT, and the controller on it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from snocp.control.factory import make_mpc
from snocp.control.fallback import shifted_correction
from snocp.control.ocp import MultipleShootingOCP, OCPSpec
from snocp.control.qp import StageQP
from snocp.runs.controller import Controller
from snocp.runs.episode import run_episode


def _spec(soft: float, **kw) -> OCPSpec:
    return OCPSpec(
        nx=4,
        nu=2,
        horizon=12,
        dt=0.05,
        Q=(10, 0.5, 10, 0.5),
        R=(0.1, 0.1),
        Q_terminal=(100, 10, 100, 10),
        x_lower=(-2.9, -8, -2.9, -8),
        x_upper=(2.9, 8, 2.9, 8),
        u_lower=(-1.5, -1.5),
        u_upper=(1.5, 1.5),
        ipopt={"tol": 1e-10},
        soft_bound_weight=soft,
        **kw,
    )


@pytest.mark.parametrize("soft,proximal", [(0.0, 0.0), (1000.0, 0.0), (0.0, 0.5)])
def test_hpipm_solves_the_ipopt_ltv_qp(soft, proximal):
    """Random LTV data, some of it with active input and (soft) state bounds: the plan, the cost and
    the multipliers in the NLP's layout equal a tight IPOPT solve of the same QP."""
    spec = _spec(soft, proximal_weight=proximal)
    ref, qp = MultipleShootingOCP(spec, None), StageQP(spec)
    rng = np.random.default_rng(1)
    N, nx, nu = spec.horizon, spec.nx, spec.nu
    active = 0
    for _ in range(10):
        x0 = rng.uniform(-1, 1, nx)
        goal = np.r_[rng.uniform(-2.5, 2.5), 0, rng.uniform(-2.5, 2.5), 0]
        lin = (
            rng.normal(0, 0.5, (nx, N)),
            rng.normal(0, 0.5, (nu, N)),
            rng.normal(0, 3, (nx, N)),
            rng.normal(0, 1, (N, nx, nx)),
            rng.normal(0, 1, (N, nx, nu)),
        )
        guess = ref.initial_plan(x0)
        a, b = ref.solve(x0, goal, guess, lin), qp.solve(x0, goal, guess, lin)
        assert a.status == "Solve_Succeeded" and b.status == "Solve_Succeeded" and b.success
        assert np.allclose(a.plan.X, b.plan.X, atol=1e-4) and np.allclose(a.plan.U, b.plan.U, atol=1e-4)
        assert np.isclose(a.cost, b.cost, rtol=5e-5, atol=1e-6)  # HPIPM "speed" tolerances
        assert b.max_violation < 1e-6
        assert np.isclose(b.guess_cost, ref.cost(guess, goal), rtol=1e-12)  # the line search's start
        assert np.allclose(a.plan.lam_g, b.plan.lam_g, atol=1e-3 * max(1.0, np.abs(a.plan.lam_g).max()))
        if soft:
            assert np.allclose(a.plan.S, b.plan.S, atol=1e-4)
        active += int(np.sum(np.isclose(np.abs(b.plan.U), 1.5, atol=1e-6)))
    assert active > 0  # the bounds were exercised, not only the unconstrained QP


def test_hpipm_controller_matches_the_ipopt_controller(small_arm):
    """The structured SQP with HPIPM QPs follows the same closed loop as with IPOPT QPs."""
    problem, art, _ = small_arm
    ip = replace(problem, structured=replace(problem.structured, qp_solver="ipopt"))
    hp = replace(problem, structured=replace(problem.structured, qp_solver="hpipm"))
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    eps = {}
    for name, p in (("ipopt", ip), ("hpipm", hp)):
        ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
        assert (ctrl.mpc.qp is ctrl.mpc.ocp) == (name == "ipopt")
        eps[name] = run_episode(p, ctrl, 0, x0, goal, seed=0)
    assert all(r.status == "Solve_Succeeded" and not r.fallback for r in eps["hpipm"].records)
    assert np.abs(eps["ipopt"].X - eps["hpipm"].X).max() < 1e-3
    assert np.linalg.norm(eps["hpipm"].X[-1, [0, 2]] - goal) < 0.25 * np.linalg.norm(x0[[0, 2]] - goal)


@pytest.mark.parametrize("qp_solver", ["ipopt", "hpipm"])
def test_an_infeasible_qp_is_recorded_in_both_backends(small_arm, qp_solver):
    """A start past the hard angle bound with no speed to return (node 1 = node 0 + dt * speed)
    makes every QP infeasible: neither backend reports success, the status is recorded, and the
    controller applies a finite, bounded u (IPOPT ends at its iteration limit, which the
    controller, as for every IPOPT solve, treats as usable; HPIPM stops at its own limit)."""
    problem, art, _ = small_arm
    p = replace(problem, structured=replace(problem.structured, qp_solver=qp_solver, exact_fallback=False))
    ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
    ctrl.reset([0.3, -0.3])
    x = np.array([3.5, 0.0, 0.0, 0.0])
    us = [ctrl(x) for _ in range(2)]
    assert all(r.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level") for r in ctrl.records)
    assert all(np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.5) for u in us)


def test_hpipm_iteration_limit_is_recorded(small_arm):
    problem, art, _ = small_arm
    p = replace(
        problem, structured=replace(problem.structured, qp_solver="hpipm", qp_options={"hpipm": {"iter_max": 1}})
    )
    ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
    ctrl.reset([0.3, -0.3])
    ctrl(np.array([0.5, 0.0, -0.5, 0.0]))
    assert ctrl.records[-1].status == "Maximum_Iterations_Exceeded"


def test_the_shifted_linearisation_equals_a_fresh_one(small_arm):
    """Reusing the accepted plan's A, B for the shifted plan (two new nodes) changes nothing."""
    problem, art, _ = small_arm
    mpc = make_mpc(problem, art.export_dir, "structured")
    ctrl = Controller(problem, mpc, "structured")
    ctrl.reset([0.3, -0.3])
    x = np.array([0.2, 0.1, -0.1, 0.0])
    ctrl(x)
    plan, lin, on_exact, _ = mpc._carry  # (plan, linearisation, on the exact tangent?, its d)
    assert plan is mpc.memory.plan and lin is not None and not on_exact
    guess = mpc.ocp.shift(plan)
    guess.X[:, 0] = x + 0.01
    for a, b in zip(mpc._shifted_linearization(guess, lin), mpc.linearize(guess)):
        assert np.allclose(a, b, atol=1e-12)
    assert mpc.linearizer.has_exact  # the fallback's tangent: the same on the exact path
    on_tangent = mpc.linearize(plan, exact=True)
    for a, b in zip(mpc._shifted_linearization(guess, on_tangent, exact=True), mpc.linearize(guess, exact=True)):
        assert np.allclose(a, b, atol=1e-12)


def test_the_lagged_fallback_is_the_default_and_shifts_with_the_plan(small_arm):
    """The structured mode built from a problem file runs the lagged fallback tangent (A, B plus
    J - [A B]), on HPIPM QPs as on IPOPT QPs: a step held on the fallback keeps its correction for
    the next step, moved with the plan's nodes (where they are the same points, the corrected
    linearisation along the shifted plan is J), and that next step needs no J pass of its own."""
    problem, art, _ = small_arm
    for qp_solver in ("ipopt", "hpipm"):
        p = replace(problem, structured=replace(problem.structured, qp_solver=qp_solver))
        mpc = make_mpc(p, art.export_dir, "structured")
        assert mpc.options.fallback_tangent == "lagged" and mpc.options.gap_retry and mpc.linearizer.has_exact
        ctrl = Controller(p, mpc, "structured")
        ctrl.reset([0.3, -0.3])
        mpc.fallback.hold = 3  # as after a stall: the next steps on the fallback
        x = np.array([0.2, 0.1, -0.1, 0.0])
        ctrl(x)
        plan, lin, on_fallback, _ = mpc._carry
        assert on_fallback and plan is mpc.memory.plan and mpc.fallback.E is not None and mpc.exact_evaluations == 1
        N = mpc.spec.horizon
        mpc._refresh(plan)  # E taken at the accepted plan itself
        E, E_at = shifted_correction(mpc.fallback.E, mpc.fallback.E_at)
        guess = mpc.ocp.shift(plan)
        assert np.array_equal(E_at[0][:, : N - 1], guess.X[:, : N - 1])
        saved = mpc.fallback.E
        mpc.fallback.E = E
        moved, fresh = mpc.fallback.corrected(mpc.linearize(guess)), mpc.linearize(guess, exact=True)
        mpc.fallback.E = saved
        for a, b in zip(moved[3:], fresh[3:]):
            assert np.allclose(a[: N - 1], b[: N - 1], atol=1e-12)
        passes = mpc.exact_evaluations
        ctrl(x + 0.01)  # the next step on the fallback, from the carry
        assert mpc.records[-1].solves >= 1 and mpc.exact_evaluations == passes


@pytest.mark.parametrize(
    "structured,message",
    [
        ({"qp_solver": "hpipn"}, "structured.qp_solver: expected one of"),
        ({"qp_options": {"hpipm": {"mode": "fast"}}}, "structured.qp_options.hpipm.mode: expected one of"),
        (
            {"qp_options": {"hpipm": {"iter_mx": 3}}},
            "structured.qp_options.hpipm.iter_mx: unknown key (did you mean 'iter_max'?)",
        ),
        ({"qp_options": {"inf": -1.0}}, "structured.qp_options.inf: expected a positive number"),
    ],
)
def test_qp_solver_fields_are_validated(structured, message):
    import copy

    from snocp.problem import ConfigError, problem_from_dict
    from tests.conftest import small_arm_config

    cfg = copy.deepcopy(small_arm_config())
    cfg["structured"].update(structured)
    with pytest.raises(ConfigError) as err:
        problem_from_dict(cfg, "arm.yaml", resolve=False)
    assert str(err.value).startswith("arm.yaml: " + message.split(":")[0]) and message in str(err.value), str(err.value)


# ------------------------------------------------------------------------- fatrop (ocp.solver)
@pytest.mark.parametrize("soft", [0.0, 1000.0])
def test_fatrop_solves_the_same_nlp_as_ipopt(small_arm, soft):
    """The nonlinear NLP on the learned model, laid out stage by stage for fatrop: the same plan
    and (converted back to the NLP's layout) the same multipliers as IPOPT, both at tight tolerance;
    a shifted warm start with those multipliers converges again."""
    from snocp.control.factory import ocp_spec
    from snocp.model import export

    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"])
    spec = replace(ocp_spec(problem), soft_bound_weight=soft, ipopt={"tol": 1e-9, "print_level": 0})
    a = MultipleShootingOCP(spec, f)
    b = MultipleShootingOCP(replace(spec, solver="fatrop", fatrop={"tol": 1e-9}), f)
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.0, 0.4, 0.0])
    ra, rb = a.solve(x0, goal, a.initial_plan(x0)), b.solve(x0, goal, b.initial_plan(x0))
    assert ra.status == "Solve_Succeeded" and rb.status == "Solve_Succeeded", (ra.status, rb.status)
    assert np.abs(ra.plan.X - rb.plan.X).max() < 1e-5 and np.abs(ra.plan.U - rb.plan.U).max() < 1e-5
    assert np.isclose(ra.cost, rb.cost, rtol=1e-7)
    assert np.abs(ra.plan.lam_g - rb.plan.lam_g).max() < 1e-4 * max(1.0, np.abs(ra.plan.lam_g).max())
    warm = b.solve(x0, goal, b.shift(rb.plan))
    assert warm.status == "Solve_Succeeded" and warm.max_violation < 1e-6


def test_fatrop_autodiff_controller_reaches_toward_the_goal(small_arm):
    problem, art, _ = small_arm
    p = replace(problem, ocp=replace(problem.ocp, solver="fatrop"))
    ctrl = Controller(p, make_mpc(p, art.export_dir, "autodiff"), "autodiff")
    assert ctrl.mpc.ocp.fatrop
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    ep = run_episode(p, ctrl, 0, x0, goal, seed=0)
    assert all(r.status == "Solve_Succeeded" for r in ep.records)
    assert np.linalg.norm(ep.X[-1, [0, 2]] - goal) < 0.25 * np.linalg.norm(x0[[0, 2]] - goal)


def test_ocp_solver_is_validated():
    import copy

    from snocp.problem import ConfigError, problem_from_dict
    from tests.conftest import small_arm_config

    cfg = copy.deepcopy(small_arm_config())
    cfg["ocp"]["solver"] = "fatrob"
    with pytest.raises(ConfigError, match=r"^arm.yaml: ocp.solver: expected one of"):
        problem_from_dict(cfg, "arm.yaml", resolve=False)
    cfg["ocp"]["solver"], cfg["ocp"]["fatrop"] = "fatrop", ["tol"]
    with pytest.raises(ConfigError, match=r"^arm.yaml: ocp.fatrop: expected a mapping of fatrop options"):
        problem_from_dict(cfg, "arm.yaml", resolve=False)
    cfg["ocp"]["fatrop"] = {"warm_start_init_point": True}
    with pytest.raises(ConfigError, match=r"^arm.yaml: ocp.fatrop.warm_start_init_point: not a fatrop option$"):
        problem_from_dict(cfg, "arm.yaml", resolve=False)
    cfg["ocp"]["fatrop"] = {"mu_init": 1e-3, "tol": 1e-6}
    assert problem_from_dict(cfg, "arm.yaml", resolve=False).ocp.fatrop == {"mu_init": 1e-3, "tol": 1e-6}


def test_trial_function_equals_linearize_and_cost(small_arm):
    """The line search's one-call trial evaluation (f, A, B and the cost along a plan) equals
    ``linearize`` and the OCP's cost, with a nonzero x_o and on the exact tangent too."""
    from snocp.control.factory import ocp_spec
    from snocp.control.sqp import SQPController, SQPOptions
    from snocp.model import export

    problem, art, _ = small_arm
    AB = export.load_function(art.export_dir / export.FUNCTION_FILES["AB"])
    tangent = export.tangent_function(export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"]))
    for soft in (0.0, 100.0):
        spec = replace(ocp_spec(problem), soft_bound_weight=soft)
        c = SQPController(spec, AB, SQPOptions(state_offset=(0.3, -0.1, 0.2, 0.05)), exact=tangent)
        c.reset(np.array([0.4, 0.0, -0.3, 0.0]))
        rng = np.random.default_rng(3)
        plan = c.ocp.initial_plan(np.zeros(4))
        plan.X += rng.normal(0, 0.3, plan.X.shape)
        plan.U += rng.normal(0, 0.3, plan.U.shape)
        for exact in (False, True):
            lin, cost = c._trial(plan, exact)
            for a, b in zip(lin, c.linearize(plan, exact)):
                assert np.allclose(a, b, atol=1e-12)
            assert np.isclose(cost, c.ocp.cost(plan, c.goal), rtol=1e-12)


def test_affine_gather_evaluates_entrywise_affine_expressions():
    """AffineGather gives a + b v_j for outputs that each depend on at most one entry of v (the
    QP's constraint data), infinite constants included, and refuses any other expression."""
    import casadi as ca

    from snocp.control.qp import AffineGather

    v = ca.SX.sym("v", 3)
    outputs = ca.vertcat(2.0 * v[2] + 1.0, -v[0], ca.SX(-np.inf), 0.5 * v[2], ca.SX(4.0))
    gather = AffineGather(v, outputs)
    value = np.array([0.3, -1.2, 2.5])
    want = np.array(ca.Function("f", [v], [outputs])(value)).ravel()
    assert gather.size == 5
    assert np.array_equal(gather(value), want)
    for bad in (v[0] * v[1], v[0] + v[1]):
        with pytest.raises(ValueError, match="AffineGather"):
            AffineGather(v, ca.vertcat(bad, v[2]))
