"""The MPPI controller's knobs (snocp.mppi) and the tuning benchmark's setting parser."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytorch_mppi")
import torch  # noqa: E402

from snocp.cost import Cost  # noqa: E402
from snocp.mppi import MPPIController, _torch_quadratic  # noqa: E402
from snocp.ocp import OCPSpec  # noqa: E402


class Damped(torch.nn.Module):
    """xdot = (x1, u - x1): a damped double integrator, batched."""

    def forward(self, x, u):
        return torch.stack([x[..., 1], u[..., 0] - x[..., 1]], -1)


def spec(angles=(), cost=None):
    Q, R, QN = (1.0, 0.1), (0.01,), (10.0, 1.0)
    return OCPSpec(nx=2, nu=1, horizon=10, dt=0.1, Q=Q, R=R, Q_terminal=QN, x_lower=(-np.inf, -5.0),
                   x_upper=(np.inf, 5.0), u_lower=(-1.0,), u_upper=(1.0,),
                   cost=cost if cost is not None else Cost.quadratic(Q, R, QN, angles))


def actions(ctrl, steps=5):
    ctrl.reset(np.array([0.5, 0.0]))
    x, out = np.array([0.0, 0.0]), []
    for _ in range(steps):
        u = ctrl(x)
        out.append(u)
        x = x + 0.1 * np.array([x[1], u[0] - x[1]])
    return np.array(out)


@pytest.mark.parametrize("angles", [(), (0,)])
def test_the_torch_cost_is_the_casadi_cost(angles):
    sp = spec(angles)
    stage, terminal = _torch_quadratic(sp)
    rng = np.random.default_rng(0)
    X, U, G = rng.normal(scale=4, size=(9, 2)), rng.normal(size=(9, 1)), rng.normal(size=2)
    t = torch.from_numpy
    np.testing.assert_allclose(stage(t(X), t(U), t(G)).numpy(), sp.objective.stage_batch(X, U, G), rtol=1e-12)
    np.testing.assert_allclose(terminal(t(X), t(G)).numpy(), sp.objective.terminal_batch(X, G), rtol=1e-12)
    a = actions(MPPIController(sp, Damped(), 64, 1.0, (0.3,), 10))
    b = actions(MPPIController(sp, Damped(), 64, 1.0, (0.3,), 10, torch_cost=False))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_a_user_cost_goes_through_casadi():
    user = Cost.custom(2, 1, lambda x, u, g: (x[0] - g[0]) ** 4 + u[0] ** 2)
    ctrl = MPPIController(spec(cost=user), Damped(), 16, 1.0, (0.3,), 5)
    assert not ctrl.torch_cost
    assert MPPIController(spec(), Damped(), 16, 1.0, (0.3,), 5).torch_cost


@pytest.mark.parametrize("kw", [dict(variant="smppi", w_action_seq_cost=0.5), dict(variant="kmppi", num_support_pts=4),
                                dict(iterations=3), dict(sample_null_action=True, noise_abs_cost=True),
                                dict(terminal_weight=10.0)])
def test_every_knob_runs_within_the_bounds(kw):
    ctrl = MPPIController(spec(), Damped(), 32, 1.0, (0.5,), 10, **kw)
    u = actions(ctrl)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
    assert len(ctrl.records) == 5 and ctrl.consecutive_failures == 0
    assert ctrl.rollouts_per_step == kw.get("iterations", 1) * 32 * 10


def test_the_same_seed_gives_the_same_actions():
    a = actions(MPPIController(spec(), Damped(), 32, 0.1, (0.5,), 10, seed=3))
    b = actions(MPPIController(spec(), Damped(), 32, 0.1, (0.5,), 10, seed=3))
    np.testing.assert_array_equal(a, b)


def test_the_terminal_weight_scales_the_terminal_cost():
    c1 = MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4)
    c5 = MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4, terminal_weight=5.0)
    states = torch.randn(1, 8, 4, 2, dtype=torch.float64)
    np.testing.assert_allclose(c5.mppi.terminal_state_cost(states, None).numpy(),
                               5.0 * c1.mppi.terminal_state_cost(states, None).numpy(), rtol=1e-12)


def test_bad_knobs_are_refused():
    with pytest.raises(ValueError, match="variant"):
        MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4, variant="cem")
    with pytest.raises(ValueError, match="iterations"):
        MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4, iterations=0)


def test_the_tuning_benchmark_parses_settings():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "mppi_tuning.py"
    sp = importlib.util.spec_from_file_location("mppi_tuning", path)
    mod = importlib.util.module_from_spec(sp)
    sp.loader.exec_module(mod)
    s = mod.parse_setting("K=500,lambda=0.1,sigma=0.2:0.3,T=40,tw=10,variant=kmppi,null=1,it=2")
    assert s == {"num_samples": 500, "lambda": 0.1, "sigma": (0.2, 0.3), "horizon": 40, "terminal_weight": 10.0,
                 "variant": "kmppi", "sample_null_action": True, "iterations": 2}
    assert mod.label(s).startswith("K=500,lambda=0.1,sigma=0.2:0.3,T=40,tw=10")
