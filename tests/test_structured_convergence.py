"""The structured SQP and the optimum of the learned OCP.

A small control-affine model of a pendulum in (cos, sin, thdot) coordinates, fitted in seconds
to its closed-form xdot: the Jacobian-consistency term (train.jacobian_weight) must bring A
toward the model's own df/dx, and the structured SQP with the exact-tangent fallback must end,
from a perturbed start, on the plan of the SQP on the exact tangent (autodiff_sqp) to solver
tolerance.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from snocp.control.fallback import shifted_correction
from snocp.control.ocp import OCPSpec
from snocp.control.sqp import SQPController, SQPOptions
from snocp.data.dataset import Dataset
from snocp.model import export
from snocp.model.losses import relative_jacobian_gap
from snocp.model.train import build_model, fit
from snocp.problem import ModelConfig, TrainConfig


def _pendulum_data(n: int = 3000, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    th, w, u = rng.uniform(-np.pi, np.pi, n), rng.uniform(-6, 6, n), rng.uniform(-2, 2, n)
    c, s = np.cos(th), np.sin(th)
    x = np.stack([c, s, w], 1)
    xdot = np.stack([-s * w, c * w, 15.0 * s + 3.0 * u], 1)
    return Dataset(x, u[:, None], xdot, np.arange(n) % 30, {})


def _fit(weight: float) -> dict:
    model = ModelConfig(hidden=(16, 16), activation="tanh", control_affine=True)
    train = TrainConfig(epochs=25, batch_size=64, lr=3e-3, jacobian_weight=weight)
    return fit(_pendulum_data(), model, train, progress=False)


@pytest.fixture(scope="module")
def models():
    return {w: _fit(w) for w in (0.0, 0.3)}


def test_consistency_term_pulls_A_toward_the_models_jacobian(models):
    data = _pendulum_data(500, seed=1)
    x, u = torch.from_numpy(data.x), torch.from_numpy(data.u)
    gap = {w: relative_jacobian_gap(build_model(ck), x, u) for w, ck in models.items()}
    assert gap[0.3] < 0.5 * gap[0.0], gap
    assert models[0.3]["jacobian_gap"] == pytest.approx(gap[0.3], rel=0.5)


SPEC = dict(
    nx=3,
    nu=1,
    horizon=15,
    dt=0.05,
    Q=(1.0, 1.0, 0.1),
    R=(0.01,),
    Q_terminal=(10.0, 10.0, 1.0),
    x_lower=(-1.5, -1.5, -9.0),
    x_upper=(1.5, 1.5, 9.0),
    u_lower=(-2.0,),
    u_upper=(2.0,),
)
X0, GOAL = np.array([np.cos(2.5), np.sin(2.5), 0.5]), np.array([1.0, 0.0, 0.0])
CONVERGED = SQPOptions(sqp_iterations=40, step_tolerance=1e-9, first_iterations=40)  # to solver tolerance


def _perturbed_optimum(net, spec):
    """autodiff_sqp's plan from X0, a perturbed copy of it, and autodiff_sqp's plan from that."""
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    ref = SQPController(spec, tangent, CONVERGED)
    ref.reset(GOAL)
    plan, *_, ok = ref._solve_step(X0, ref.ocp.initial_plan(X0))
    assert ok
    rng = np.random.default_rng(0)
    start = type(plan)(
        plan.X + 0.05 * rng.standard_normal(plan.X.shape), plan.U + 0.05 * rng.standard_normal(plan.U.shape)
    )
    start.X[:, 0] = X0
    ref_plan, *_ = ref._solve_step(X0, start)
    return tangent, start, ref_plan


def test_structured_with_fallback_reaches_the_exact_sqp_plan(models):
    """Both fallback tangents (J at every iterate; A, B plus the lagged correction, the default)
    end on the exact SQP's plan; the lagged one with a fraction of the exact horizon passes."""
    net = export.weights_from_checkpoint(models[0.0])  # the unregularised model: A far from df/dx
    spec = OCPSpec(**SPEC, ipopt={"tol": 1e-10, "max_iter": 300})
    tangent, start, ref_plan = _perturbed_optimum(net, spec)

    def controller(AB, exact=None, **kw):
        c = SQPController(spec, AB, replace(CONVERGED, **kw), exact=exact)
        c.reset(GOAL)
        return c

    err = lambda p: max(np.max(np.abs(p.X - ref_plan.X)), np.max(np.abs(p.U - ref_plan.U)))  # noqa: E731
    bare = controller(export.ab_function(net))
    bare_plan, *_ = bare._solve_step(X0, start)
    assert err(bare_plan) > 1e-3, err(bare_plan)  # without the fallback: the structured fixed point
    passes = {}
    for tangent_kind in ("exact", "lagged"):
        fb = controller(export.ab_function(net), exact=tangent, fallback_tangent=tangent_kind)
        assert controller(export.ab_function(net), exact=tangent).options.fallback_tangent == "lagged"  # the default
        fb_plan, *_ = fb._solve_step(X0, start)
        assert err(fb_plan) < 1e-6, (tangent_kind, err(fb_plan), err(bare_plan))
        assert fb.exact_iterations > 0
        passes[tangent_kind] = fb.exact_evaluations
    assert 0 < passes["lagged"] <= passes["exact"] / 3, passes


def test_lagged_correction_is_the_exact_tangent_where_taken(models):
    """The lagged fallback's QP Jacobian A, B + (J - [A B]) equals J at the nodes it was taken at,
    and still does after the plan shifts (the nodes move with it); the gap that decides a retry
    of A, B is ||J - [A B]||_F / ||J||_F along the plan."""
    net = export.weights_from_checkpoint(models[0.0])
    spec = OCPSpec(**SPEC)
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    c = SQPController(spec, export.ab_function(net), exact=tangent)
    c.reset(GOAL)
    rng = np.random.default_rng(2)
    plan = c.ocp.initial_plan(X0)
    plan.X += rng.normal(0, 0.3, plan.X.shape)
    plan.U += rng.normal(0, 0.5, plan.U.shape)
    J = c._refresh(plan)
    for a, b in zip(c.fallback.corrected(c.linearize(plan)), J):
        assert np.allclose(a, b, atol=1e-12)
    assert c.fallback.drift(plan) == 0.0
    ab = c.linearize(plan)
    gap = np.sqrt(np.sum((J[3] - ab[3]) ** 2) + np.sum((J[4] - ab[4]) ** 2)) / np.sqrt(
        np.sum(J[3] ** 2) + np.sum(J[4] ** 2)
    )
    assert c.fallback.gap == pytest.approx(gap, rel=1e-12) and c.fallback.gap > 0.01
    shifted = c.ocp.shift(plan)
    c.fallback.E, c.fallback.E_at = shifted_correction(c.fallback.E, c.fallback.E_at)
    moved = c.fallback.corrected(c.linearize(shifted))
    fresh = c.linearize(shifted, exact=True)
    N = spec.horizon
    for a, b in zip(moved[3:], fresh[3:]):  # nodes 1..N-2 are the old nodes 2..N-1
        assert np.allclose(a[1 : N - 1], b[1 : N - 1], atol=1e-12)
    assert c.fallback.drift(shifted) > 0.0  # node 0: a new point


def test_a_stale_correction_is_caught_and_retaken(models):
    """The lagged fallback relies on its correction only where the iteration contracts: a wrong
    one (here J - [A B] scaled by -2 at the first exact evaluation) stalls, J is re-taken, and the
    SQP still ends on the exact plan."""
    net = export.weights_from_checkpoint(models[0.0])
    spec = OCPSpec(**SPEC, ipopt={"tol": 1e-10, "max_iter": 300})
    tangent, start, ref_plan = _perturbed_optimum(net, spec)
    c = SQPController(spec, export.ab_function(net), CONVERGED, exact=tangent)
    c.reset(GOAL)
    refresh, calls = c._refresh, []

    def spoiled(plan, ab=None):
        J = refresh(plan, ab)
        calls.append(1)
        if len(calls) == 1:
            c.fallback.E = tuple(-2.0 * e for e in c.fallback.E)
            return c.fallback.corrected(ab if ab is not None else c.linearize(plan))
        return J

    c._refresh = spoiled
    plan, *_ = c._solve_step(X0, start)
    assert len(calls) >= 2, calls
    assert max(np.max(np.abs(plan.X - ref_plan.X)), np.max(np.abs(plan.U - ref_plan.U))) < 1e-6


@pytest.mark.parametrize("gap_retry", [True, False])
def test_a_hold_ends_on_A_B_only_where_they_are_near_J(models, gap_retry):
    """structured.fallback_tangent lagged: when a hold ends and the last exact evaluation found A, B
    farther from J than stall_ratio (relative gap), the step starts on the fallback with J re-taken
    and the hold renewed; where they were near, the step retries A, B (and so it does without
    gap_retry, the timer alone)."""
    net = export.weights_from_checkpoint(models[0.0])
    spec = OCPSpec(**SPEC)
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    c = SQPController(
        spec, export.ab_function(net), SQPOptions(sqp_iterations=6, fallback_hold=2, gap_retry=gap_retry), exact=tangent
    )
    c.reset(GOAL)
    c.fallback.hold = 2
    x = X0
    for _ in range(2):  # two steps on the (lagged) fallback
        c(x)
    assert c.fallback.hold == 0 and c.fallback.E is not None
    for gap, predicted in ((0.9, gap_retry), (0.1, False)):
        c.fallback.hold, c.fallback.gap = 0, gap
        qps_on_J, passes = c.exact_iterations, c.exact_evaluations
        c(x)
        solves = c.records[-1].solves
        if predicted:  # no QP on A, B; J re-taken; hold renewed
            assert c.exact_iterations - qps_on_J == solves and c.exact_evaluations > passes
            assert c.fallback.hold == c.options.fallback_hold
        else:  # the first QP on A, B
            assert c.exact_iterations - qps_on_J < solves
        if c.fallback.E is None:  # (ended on a pending re-take: one more step)
            c.fallback.hold = 1
            c(x)
            assert c.fallback.E is not None


def test_stalls_in_a_row_double_the_hold_up_to_its_cap(models):
    """structured.fallback_hold_max: each stall of A, B right after a hold doubles the next hold
    (2, 4, 8, 8), so a system where A, B never converge stops paying for a stalled retry every
    few steps; a step on A, B without a stall resets it."""
    net = export.weights_from_checkpoint(models[0.0])
    spec = OCPSpec(
        nx=3,
        nu=1,
        horizon=15,
        dt=0.05,
        Q=(1.0, 1.0, 0.1),
        R=(0.01,),
        Q_terminal=(10.0, 10.0, 1.0),
        x_lower=(-1.5, -1.5, -9.0),
        x_upper=(1.5, 1.5, 9.0),
        u_lower=(-2.0,),
        u_upper=(2.0,),
    )
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    x0, goal = np.array([np.cos(2.5), np.sin(2.5), 0.5]), np.array([1.0, 0.0, 0.0])
    c = SQPController(
        spec, export.ab_function(net), SQPOptions(sqp_iterations=6, fallback_hold=2, fallback_hold_max=8), exact=tangent
    )
    c.reset(goal)
    start = c.ocp.initial_plan(x0)
    holds = []
    for _ in range(20):
        if c.fallback.hold == 0:  # this step starts on A, B
            c._solve_step(x0, start)
            holds.append(c.fallback.hold)
        else:
            c._solve_step(x0, start)
    assert holds[:4] == [2, 4, 8, 8], holds
    c.fallback.next_hold = 8
    c.fallback.hold = 0
    c.linearizer.exact_source = None  # no tangent: the step runs on A, B without a stall check
    c._solve_step(x0, start)
    assert c.fallback.next_hold == 2
