"""Issue 15: the structured SQP and the optimum of the learned OCP.

A small control-affine model of a pendulum in (cos, sin, thdot) coordinates, fitted in seconds
to its closed-form xdot: the Jacobian-consistency term (train.jacobian_weight) must bring A
toward the model's own df/dx, and the structured SQP with the exact-tangent fallback must end,
from a perturbed start, on the plan of the SQP on the exact tangent (autodiff_sqp) to solver
tolerance.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from snocp import export
from snocp.config import ModelConfig, TrainConfig
from snocp.data import Dataset
from snocp.mpc import LTVController
from snocp.ocp import OCPSpec
from snocp.train import build_model, fit, relative_jacobian_gap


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


def test_structured_with_fallback_reaches_the_exact_sqp_plan(models):
    net = export.weights_from_checkpoint(models[0.0])       # the unregularised model: A far from df/dx
    spec = OCPSpec(nx=3, nu=1, horizon=15, dt=0.05, Q=(1.0, 1.0, 0.1), R=(0.01,), Q_terminal=(10.0, 10.0, 1.0),
                   x_lower=(-1.5, -1.5, -9.0), x_upper=(1.5, 1.5, 9.0), u_lower=(-2.0,), u_upper=(2.0,),
                   ipopt={"tol": 1e-10, "max_iter": 300})
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    x0, goal = np.array([np.cos(2.5), np.sin(2.5), 0.5]), np.array([1.0, 0.0, 0.0])

    def controller(AB, exact=None):
        c = LTVController(spec, AB, sqp_iterations=40, step_tolerance=1e-9, exact=exact, first_iterations=40)
        c.reset(goal)
        return c

    ref = controller(tangent)
    plan, *_ , ok = ref._plan(x0, ref.ocp.initial_plan(x0))
    assert ok
    rng = np.random.default_rng(0)
    start = type(plan)(plan.X + 0.05 * rng.standard_normal(plan.X.shape), plan.U + 0.05 * rng.standard_normal(plan.U.shape))
    start.X[:, 0] = x0
    ref_plan, *_ = ref._plan(x0, start)
    fb = controller(export.ab_function(net), exact=tangent)
    fb_plan, *_ = fb._plan(x0, start)
    bare = controller(export.ab_function(net))
    bare_plan, *_ = bare._plan(x0, start)
    err = lambda p: max(np.max(np.abs(p.X - ref_plan.X)), np.max(np.abs(p.U - ref_plan.U)))  # noqa: E731
    assert err(bare_plan) > 1e-3, err(bare_plan)           # without the fallback: the structured fixed point
    assert err(fb_plan) < 1e-6, (err(fb_plan), err(bare_plan))
    assert fb.exact_iterations > 0


def test_stalls_in_a_row_double_the_hold_up_to_its_cap(models):
    """structured.fallback_hold_max: each stall of A, B right after a hold doubles the next hold
    (2, 4, 8, 8), so a system where A, B never converge stops paying for a stalled retry every
    few steps; a step on A, B without a stall resets it."""
    net = export.weights_from_checkpoint(models[0.0])
    spec = OCPSpec(nx=3, nu=1, horizon=15, dt=0.05, Q=(1.0, 1.0, 0.1), R=(0.01,), Q_terminal=(10.0, 10.0, 1.0),
                   x_lower=(-1.5, -1.5, -9.0), x_upper=(1.5, 1.5, 9.0), u_lower=(-2.0,), u_upper=(2.0,))
    tangent = export.tangent_function(export.dynamics_function(net, "autodiff"))
    x0, goal = np.array([np.cos(2.5), np.sin(2.5), 0.5]), np.array([1.0, 0.0, 0.0])
    c = LTVController(spec, export.ab_function(net), sqp_iterations=6, exact=tangent, fallback_hold=2,
                      fallback_hold_max=8)
    c.reset(goal)
    start = c.ocp.initial_plan(x0)
    holds = []
    for _ in range(20):
        if c._hold == 0:                       # this step starts on A, B
            c._plan(x0, start)
            holds.append(c._hold)
        else:
            c._plan(x0, start)
    assert holds[:4] == [2, 4, 8, 8], holds
    c._next_hold = 8
    c._hold = 0
    c.exact_map = None                         # no tangent: the step runs on A, B without a stall check
    c._plan(x0, start)
    assert c._next_hold == 2
