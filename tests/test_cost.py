"""The one cost object: the same l(x, u, goal), m(x, goal) in the NLP, the SQP's merit, MPPI and
the evaluation; the wrapped angle error; user costs from a file or from Python."""

from __future__ import annotations

import copy
import math

import casadi as ca
import numpy as np
import pytest
import yaml

from snocp.control.ocp import MultipleShootingOCP, OCPSpec
from snocp.problem import ConfigError, problem_from_dict
from snocp.problem.cost import Cost
from tests.conftest import ROOT


def test_quadratic_cost_matches_the_formula_and_knows_it_is_quadratic():
    c = Cost.quadratic((1.0, 2.0), (0.5,), (3.0, 4.0))
    x, u, g = np.array([0.3, -0.2]), np.array([0.7]), np.array([0.1, 0.1])
    e = x - g
    assert float(c.stage(x, u, g)) == pytest.approx(1.0 * e[0] ** 2 + 2.0 * e[1] ** 2 + 0.5 * 0.49)
    assert float(c.terminal(x, g)) == pytest.approx(3.0 * e[0] ** 2 + 4.0 * e[1] ** 2)
    assert c.quadratic_form
    X, U = np.random.default_rng(0).normal(size=(2, 6)), np.random.default_rng(1).normal(size=(1, 5))
    total = sum(float(c.stage(X[:, k], U[:, k], g)) for k in range(5)) + float(c.terminal(X[:, 5], g))
    assert c.trajectory(X, U, g) == pytest.approx(total)
    np.testing.assert_allclose(
        c.stage_batch(X[:, :5].T, U.T, g), [float(c.stage(X[:, k], U[:, k], g)) for k in range(5)]
    )


def test_wrapped_angles_cost_the_same_from_either_side_of_pi():
    c = Cost.quadratic((1.0, 0.0), (0.0,), (1.0, 0.0), angles=(0,))
    g = np.array([math.pi, 0.0])
    near, far = float(c.stage([math.pi - 0.1, 0], [0], g)), float(c.stage([-math.pi + 0.1, 0], [0], g))
    assert near == pytest.approx(far) and near == pytest.approx(4 * math.sin(0.05) ** 2)
    plain = Cost.quadratic((1.0, 0.0), (0.0,), (1.0, 0.0))
    assert float(plain.stage([-math.pi + 0.1, 0], [0], g)) > 30 * far  # unwrapped: (2 pi - 0.1)^2
    assert not c.quadratic_form


def test_custom_cost_drives_the_nlp():
    """A user cost that only asks x0 to reach 0.5: the OCP's plan ends there, and its objective
    is the user's function (not Q, R)."""

    def stage(x, u, goal):
        return 10 * (x[0] - 0.5) ** 2 + 0.01 * u[0] ** 2

    def terminal(x, goal):
        return 100 * (x[0] - 0.5) ** 2 + x[1] ** 2

    cost = Cost.custom(2, 1, stage, terminal)
    assert cost.quadratic_form
    x, u = ca.MX.sym("x", 2), ca.MX.sym("u", 1)
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], u[0])])
    sp = OCPSpec(
        nx=2,
        nu=1,
        horizon=30,
        dt=0.1,
        Q=(0.0, 0.0),
        R=(0.0,),
        Q_terminal=(0.0, 0.0),
        x_lower=(-10, -10),
        x_upper=(10, 10),
        u_lower=(-5,),
        u_upper=(5,),
        ipopt={"tol": 1e-10},
        cost=cost,
    )
    ocp = MultipleShootingOCP(sp, f)
    res = ocp.solve(np.zeros(2), np.zeros(2), ocp.initial_plan(np.zeros(2)))
    assert res.success and abs(res.plan.X[0, -1] - 0.5) < 1e-2
    assert ocp.cost(res.plan, np.zeros(2)) == pytest.approx(res.cost, rel=1e-9)
    assert res.cost == pytest.approx(cost.trajectory(res.plan.X, res.plan.U, np.zeros(2)), rel=1e-9)


def test_a_non_scalar_cost_is_refused():
    with pytest.raises(ValueError, match="stage cost: expected a scalar expression"):
        Cost.custom(2, 1, lambda x, u, g: x)


def _arm_doc():
    return copy.deepcopy(yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text()))


def test_cost_from_a_file_named_in_the_problem(tmp_path):
    (tmp_path / "mycost.py").write_text(
        "def stage(x, u, goal):\n    return (x[0] - goal[0]) ** 2 + 0.1 * u[0] ** 2\n"
        "def terminal(x, goal):\n    return 5 * (x[0] - goal[0]) ** 2\n"
    )
    from snocp.control.factory import ocp_spec, problem_cost

    doc = _arm_doc()
    doc["ocp"].update(stage_cost="mycost.py:stage", terminal_cost="mycost.py:terminal")
    problem = problem_from_dict(doc, "p.yaml", tmp_path)
    c = problem_cost(problem)
    assert float(c.stage([1.0, 0, 0, 0], [1.0, 0], [0, 0, 0, 0])) == pytest.approx(1.1)
    assert float(c.terminal([1.0, 0, 0, 0], [0, 0, 0, 0])) == pytest.approx(5.0)
    assert ocp_spec(problem).objective is c


def test_cost_errors_name_the_field(tmp_path):
    doc = _arm_doc()
    doc["ocp"]["terminal_cost"] = "mycost.py:terminal"
    with pytest.raises(ConfigError, match="p.yaml: ocp.terminal_cost: needs ocp.stage_cost"):
        problem_from_dict(doc, "p.yaml", tmp_path)
    doc = _arm_doc()
    doc["ocp"]["stage_cost"] = "no_such_file.py:stage"
    with pytest.raises(ConfigError, match="p.yaml: ocp.stage_cost: cannot load 'no_such_file.py:stage'"):
        problem_from_dict(doc, "p.yaml", tmp_path)


def test_mppi_and_the_evaluation_use_the_same_cost():
    pytest.importorskip("pytorch_mppi")
    import torch

    from snocp.control.mppi import MPPIController

    cost = Cost.quadratic((1.0, 2.0), (0.5,), (3.0, 4.0))
    sp = OCPSpec(
        nx=2,
        nu=1,
        horizon=5,
        dt=0.1,
        Q=(1.0, 2.0),
        R=(0.5,),
        Q_terminal=(3.0, 4.0),
        x_lower=(-np.inf, -np.inf),
        x_upper=(np.inf, np.inf),
        u_lower=(-1,),
        u_upper=(1,),
        cost=cost,
    )

    class Zero(torch.nn.Module):
        def forward(self, x, u):
            return torch.zeros_like(x)

    ctrl = MPPIController(sp, Zero(), 20, 1.0, (0.3,), 5)
    ctrl.reset(np.array([0.1, 0.2]))
    X, U = np.random.default_rng(2).normal(size=(7, 2)), np.random.default_rng(3).normal(size=(7, 1))
    stage = ctrl.mppi.running_cost(torch.from_numpy(X), torch.from_numpy(U)).numpy()
    np.testing.assert_allclose(stage, cost.stage_batch(X, U, np.array([0.1, 0.2])), rtol=1e-12)
