"""Offset-free MPC (structured.disturbance_gain): the controller estimates a constant additive
disturbance on xdot from its one-step prediction errors and plans with it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from snocp.control.factory import make_mpc
from snocp.model import export
from snocp.problem import ConfigError, problem_from_dict


def test_disturbance_estimate_converges_to_a_constant_bias_and_is_planned_with(small_arm):
    """A plant that is the learned model plus a constant c on the velocity rows: with gain 0.5 on
    the velocity entries d converges to c there and stays 0 elsewhere; the planned first step then
    predicts the plant's next state (one-step error near zero), which it does not without d."""
    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"])
    c = np.array([0.0, 0.8, 0.0, -0.5])
    dt = problem.env.dt
    errors = {}
    for gain in (0.0, 0.5):
        p = replace(
            problem,
            structured=replace(
                problem.structured, disturbance_gain=gain, disturbance_indices=(1, 3), qp_solver="hpipm"
            ),
        )
        ctrl = make_mpc(p, art.export_dir, "structured", art.checkpoint)
        ctrl.reset(np.array([0.3, 0.0, -0.3, 0.0]))
        x, err = np.array([0.0, 0.0, 0.0, 0.0]), []
        for _ in range(30):
            u = ctrl(x)
            predicted = ctrl.memory.plan.X[:, 1]
            x = x + dt * (np.array(f(x, u)).ravel() + c)  # the plant: the model plus c
            err.append(np.abs(predicted - x).max())
        errors[gain] = err
        if gain == 0.0:
            assert np.all(ctrl.estimator.d == 0.0)
        else:
            assert np.allclose(ctrl.estimator.d[[1, 3]], c[[1, 3]], atol=1e-3)
            assert np.all(ctrl.estimator.d[[0, 2]] == 0.0)
    assert np.median(errors[0.5][-10:]) < 0.1 * np.median(errors[0.0][-10:])


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("disturbance_gain", 1.5, "structured.disturbance_gain: expected a number <= 1.0, got 1.5"),
        ("disturbance_gain", -0.1, "structured.disturbance_gain: expected a number >= 0.0, got -0.1"),
        ("disturbance_indices", [0, 9], "structured.disturbance_indices: expected state indices in 0..3, got 9"),
    ],
)
def test_disturbance_fields_are_checked(field, value, message):
    import yaml

    from tests.conftest import ROOT

    doc = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    doc["structured"][field] = value
    with pytest.raises(ConfigError) as exc:
        problem_from_dict(doc, "arm.yaml", resolve=False)
    assert message in str(exc.value)


def test_exploration_noise_is_not_read_as_a_disturbance(small_arm):
    """Aggregation's noisy controller tells the MPC the control the plant received: on a plant that
    is exactly the learned model, d stays at zero under noise (it absorbed B * noise before)."""
    from snocp.runs.aggregate import NoisyController

    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"])
    p = replace(
        problem,
        structured=replace(problem.structured, disturbance_gain=0.5, disturbance_indices=(1, 3), qp_solver="hpipm"),
    )
    std = 0.3 * 0.5 * (np.array(p.ocp.u_upper) - np.array(p.ocp.u_lower))
    mpc = make_mpc(p, art.export_dir, "structured", art.checkpoint)
    noisy = NoisyController(p, mpc, std, np.random.default_rng(0), noisy_steps=20)
    noisy.reset(np.array([0.3, -0.3]))
    x = np.zeros(4)
    for _ in range(15):
        u = np.asarray(noisy(x), dtype=float)
        assert np.array_equal(mpc.records[-1].u, u)  # the applied (noisy) control is the one recorded
        x = x + p.env.dt * np.array(f(x, u)).ravel()  # the plant: the model itself
    assert np.abs(mpc.estimator.d).max() < 1e-6
    mpc.reset(np.zeros(4))  # without the correction d would carry B * noise
    x = np.zeros(4)
    for _ in range(15):
        u = mpc(x)
        x = x + p.env.dt * np.array(f(x, np.clip(u + std, p.ocp.u_lower, p.ocp.u_upper))).ravel()
    assert np.abs(mpc.estimator.d).max() > 1e-2


def test_the_steady_control_holds_the_goal_under_the_model_plus_d(small_arm):
    """structured.target_control: u_s makes the goal a rest point of the model plus the disturbance
    estimate on the disturbance rows (the velocity entries here), and stays inside the control box."""
    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"])
    p = replace(
        problem,
        structured=replace(
            problem.structured, disturbance_gain=0.5, disturbance_indices=(1, 3), qp_solver="hpipm", target_control=True
        ),
    )
    mpc = make_mpc(p, art.export_dir, "structured", art.checkpoint)
    goal = np.array([0.4, 0.0, -0.3, 0.0])
    mpc.reset(goal)
    mpc.estimator.d = np.array([0.0, 0.7, 0.0, -0.4])
    u_s = mpc.estimator.steady_control(goal)
    assert np.abs((np.array(f(goal, u_s)).ravel() + mpc.estimator.d)[[1, 3]]).max() < 1e-6
    mpc.estimator.d = np.array([0.0, 1e4, 0.0, -1e4])  # no torque in the box can hold that
    u_s = mpc.estimator.steady_control(goal)
    assert np.all(u_s >= np.array(p.ocp.u_lower) - 1e-12) and np.all(u_s <= np.array(p.ocp.u_upper) + 1e-12)
    assert np.isclose(np.abs(u_s).max(), p.ocp.u_upper[0])


def test_target_control_removes_the_offset_that_a_dear_holding_torque_leaves(small_arm):
    """A plant that is the learned model plus a constant push c on the velocity rows, and a dear
    torque (R x 30): offset-free MPC learns c, but costing u it stops where the torque that holds the
    goal against c costs as much as the distance left. Costing u - u_s (the holding torque) it
    reaches the goal."""
    problem, art, _ = small_arm
    f = export.load_function(art.export_dir / export.FUNCTION_FILES["autodiff"])
    c = np.array([0.0, 1.5, 0.0, -1.5])
    dt = problem.env.dt
    goal = np.array([0.3, 0.0, -0.3, 0.0])
    final = {}
    for target in (False, True):
        p = replace(
            problem,
            ocp=replace(problem.ocp, R=tuple(30.0 * np.array(problem.ocp.R))),
            structured=replace(
                problem.structured,
                disturbance_gain=0.5,
                disturbance_indices=(1, 3),
                qp_solver="hpipm",
                target_control=target,
            ),
        )
        mpc = make_mpc(p, art.export_dir, "structured", art.checkpoint)
        mpc.reset(goal)
        x = np.zeros(4)
        for _ in range(120):
            u = mpc(x)
            x = x + dt * (np.array(f(x, u)).ravel() + c)
        assert (mpc.u_target is not None) is target
        assert mpc.target().shape == ((6, p.ocp.horizon + 1) if target else (4,))
        final[target] = np.abs((x - goal)[[0, 2]]).max()
    assert final[False] > 0.015 and final[True] < 0.2 * final[False]  # measured: 0.022 and 0.0020


def test_target_control_is_checked_and_hashed_only_if_set():
    import yaml

    from tests.conftest import ROOT

    doc = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    base = problem_from_dict(doc, "arm.yaml", resolve=False)
    doc["structured"]["target_control"] = "yes"
    with pytest.raises(ConfigError) as exc:
        problem_from_dict(doc, "arm.yaml", resolve=False)
    assert "structured.target_control: expected true or false, got 'yes'" in str(exc.value)
    doc["structured"]["target_control"] = False
    assert problem_from_dict(doc, "arm.yaml", resolve=False).section_hash("structured") == base.section_hash(
        "structured"
    )
    doc["structured"]["target_control"] = True
    assert problem_from_dict(doc, "arm.yaml", resolve=False).structured.target_control is True
    assert problem_from_dict(doc, "arm.yaml", resolve=False).section_hash("structured") != base.section_hash(
        "structured"
    )
