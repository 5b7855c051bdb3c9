"""The MPPI controller's knobs (snocp.control.mppi) and the tuning benchmark's setting parser."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pytorch_mppi")
import torch  # noqa: E402

from snocp.control.mppi import MPPIController, _torch_quadratic  # noqa: E402
from snocp.control.ocp import OCPSpec  # noqa: E402
from snocp.problem.cost import Cost  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class Damped(torch.nn.Module):
    """xdot = (x1, u - x1): a damped double integrator, batched."""

    def forward(self, x, u):
        return torch.stack([x[..., 1], u[..., 0] - x[..., 1]], -1)


def spec(angles=(), cost=None):
    Q, R, QN = (1.0, 0.1), (0.01,), (10.0, 1.0)
    return OCPSpec(
        nx=2,
        nu=1,
        horizon=10,
        dt=0.1,
        Q=Q,
        R=R,
        Q_terminal=QN,
        x_lower=(-np.inf, -5.0),
        x_upper=(np.inf, 5.0),
        u_lower=(-1.0,),
        u_upper=(1.0,),
        cost=cost if cost is not None else Cost.quadratic(Q, R, QN, angles),
    )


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


@pytest.mark.parametrize(
    "kw",
    [
        dict(variant="smppi", w_action_seq_cost=0.5),
        dict(variant="kmppi", num_support_pts=4),
        dict(iterations=3),
        dict(sample_null_action=True, noise_abs_cost=True),
        dict(terminal_weight=10.0),
    ],
)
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
    np.testing.assert_allclose(
        c5.mppi.terminal_state_cost(states, None).numpy(),
        5.0 * c1.mppi.terminal_state_cost(states, None).numpy(),
        rtol=1e-12,
    )


def test_bad_knobs_are_refused():
    with pytest.raises(ValueError, match="variant"):
        MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4, variant="cem")
    with pytest.raises(ValueError, match="iterations"):
        MPPIController(spec(), Damped(), 8, 1.0, (0.3,), 4, iterations=0)


def _arm_problem(tmp_path, **mppi):
    """problems/arm_reach.yaml with ``mppi`` written over its mppi section, loaded from YAML
    (no plant: the controller needs only the OCP and the model)."""
    import yaml

    from snocp.problem import load_problem

    doc = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    doc["mppi"].update(mppi)
    path = tmp_path / "arm.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return load_problem(path, resolve=False)


def _untrained_checkpoint(problem):
    """A checkpoint of the problem's network with its initial weights (no data, no training)."""
    from snocp.model.net import StructuredDynamics

    m = problem.model
    torch.manual_seed(0)
    net = StructuredDynamics(problem.nx, problem.nu, m.hidden, m.activation, m.state_offset, m.control_affine).double()
    return {
        "nx": problem.nx,
        "nu": problem.nu,
        "state_dict": net.state_dict(),
        "model": {
            "hidden": list(m.hidden),
            "activation": m.activation,
            "state_offset": m.state_offset,
            "control_affine": m.control_affine,
        },
    }


def _build(problem):
    from snocp.control.factory import BUILDERS

    return BUILDERS["mppi"](problem, None, _untrained_checkpoint(problem))


def test_the_problem_file_defaults_are_the_controllers():
    """An mppi section without the knobs builds the controller of MPPIController's own defaults."""
    import dataclasses
    import inspect

    from snocp.problem import MPPIConfig

    params = inspect.signature(MPPIController).parameters
    knobs = [
        f.name
        for f in dataclasses.fields(MPPIConfig)
        if f.name not in ("num_samples", "lambda_", "noise_sigma", "horizon")
    ]
    assert set(knobs) < set(params)
    for name in knobs:
        assert getattr(MPPIConfig(), name) == params[name].default, name


@pytest.mark.parametrize(
    "fields,library",
    [
        (
            dict(terminal_weight=3.0, iterations=2, sample_null_action=True, noise_abs_cost=True, bound_penalty=50.0),
            "MPPI",
        ),
        (dict(variant="smppi", w_action_seq_cost=0.5, delta_t=0.05), "SMPPI"),
        (dict(variant="kmppi", num_support_pts=6, kernel_sigma=3.0), "KMPPI"),
    ],
)
def test_every_mppi_field_reaches_the_controller(tmp_path, fields, library):
    problem = _arm_problem(tmp_path, **fields)
    for k, v in fields.items():
        assert getattr(problem.mppi, k) == v, k
    ctrl = _build(problem)
    for k, v in fields.items():
        assert getattr(ctrl, k) == v, k
    lib = ctrl.mppi
    assert type(lib).__name__ == library
    assert (ctrl.num_samples, ctrl.horizon, ctrl.lambda_, ctrl.noise_sigma) == (1000, 20, 0.05, (0.12, 0.04))
    assert (lib.K, lib.T, lib.lambda_) == (1000, 20, 0.05)
    assert lib.sample_null_action == fields.get("sample_null_action", False)
    assert lib.noise_abs_cost == fields.get("noise_abs_cost", False)
    assert ctrl.rollouts_per_step == fields.get("iterations", 1) * 1000 * 20
    if library == "SMPPI":
        assert (lib.w_action_seq_cost, lib.delta_t) == (0.5, 0.05)
    if library == "KMPPI":
        assert lib.num_support_pts == 6 and lib.interpolation_kernel.sigma == 3.0
    states = torch.zeros(1, 3, 2, 4, dtype=torch.float64)
    states[..., 0] = 1.0  # 1 rad off the goal at the end: terminal cost 100 x weight
    np.testing.assert_allclose(
        lib.terminal_state_cost(states, None).numpy(), 100.0 * fields.get("terminal_weight", 1.0)
    )
    x = np.array([2.0, 0.0, 0.0, 0.0])  # 2.9 - 2.0 rad: within the bounds; 3.0 is 0.1 past x_upper
    u, g = np.zeros(2), np.zeros(4)
    ctrl.reset(g)
    inside = lib.running_cost(torch.tensor(x[None]), torch.tensor(u[None])).item()
    x[0] = 3.0
    outside = lib.running_cost(torch.tensor(x[None]), torch.tensor(u[None])).item()
    assert outside - inside == pytest.approx(10.0 * (9.0 - 4.0) + fields.get("bound_penalty", 1e3) * 0.1)


def test_kmppi_without_support_points_takes_half_the_horizon(tmp_path):
    ctrl = _build(_arm_problem(tmp_path, variant="kmppi"))
    assert ctrl.num_support_pts == ctrl.mppi.num_support_pts == 10
    one = _build(_arm_problem(tmp_path, variant="kmppi", horizon=1))  # pytorch-mppi's T // 2 would be 0
    assert one.num_support_pts == 1
    u = actions_arm(one)
    assert np.all(np.isfinite(u))


def actions_arm(ctrl, steps=2):
    ctrl.reset(np.zeros(4))
    return np.array([ctrl(np.array([0.5, 0.0, -0.5, 0.0])) for _ in range(steps)])
