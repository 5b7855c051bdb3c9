"""``ocp.approach_time``: each episode's reference moves from the start state to the goal along a
minimum-jerk path (snocp.control.approach), read and checked by the problem reader."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from snocp.control.approach import approach_reference, minimum_jerk
from snocp.control.factory import make_mpc, ocp_spec
from snocp.problem import ConfigError, load_problem
from snocp.runs.controller import Controller
from snocp.runs.episode import run_episode
from tests.conftest import small_arm_config, write_problem


def test_minimum_jerk_rises_from_0_to_1_with_flat_ends():
    tau = np.linspace(0.0, 1.0, 201)
    s = minimum_jerk(tau)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) > 0)
    assert np.isclose(s[100], 0.5)
    h = 1e-4  # zero velocity at both ends, the largest (15/8) at the middle
    assert abs(minimum_jerk(h) / h) < 1e-6 and abs((1.0 - minimum_jerk(1.0 - h)) / h) < 1e-6
    assert np.isclose((minimum_jerk(0.5 + h) - minimum_jerk(0.5 - h)) / (2 * h), 15 / 8)
    assert minimum_jerk(-1.0) == 0.0 and minimum_jerk(2.0) == 1.0


def test_the_reference_runs_from_the_start_to_the_goal():
    x0, goal = np.array([1.0, -2.0, 0.5]), np.array([0.0, 0.0, 1.5])
    R = approach_reference(x0, goal, 10)
    assert R.shape == (3, 11)
    assert np.array_equal(R[:, 0], x0) and np.allclose(R[:, -1], goal)
    assert np.allclose(R[:, 5], 0.5 * (x0 + goal))
    with pytest.raises(ValueError, match="approach steps"):
        approach_reference(x0, goal, 0)


def test_each_episode_tracks_its_own_path_to_the_goal(small_arm):
    """The first step's state starts the reference; its step-0 window is the path's first N + 1
    columns, its end the goal; the next episode starts its own; unset, the nodes track the goal."""
    problem, art, _ = small_arm
    p = replace(problem, ocp=replace(problem.ocp, approach_time=0.5))
    dt, N = p.env.dt, p.ocp.horizon
    steps = round(0.5 / dt)
    assert ocp_spec(p, art.export_dir).approach_steps == steps
    ctrl = Controller(p, make_mpc(p, art.export_dir, "structured"), "structured")
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    e = run_episode(p, ctrl, 0, x0, goal, seed=0)
    ref = ctrl.mpc.reference
    assert ref.shape == (4, steps + 2)
    assert np.array_equal(ref[:, :-1], approach_reference(e.X[0], e.goal, steps))
    assert np.array_equal(ref[:, -1], e.goal)
    ctrl.mpc.records.clear()
    assert np.array_equal(ctrl.mpc.target()[:4], ref[:, np.minimum(np.arange(N + 1), steps + 1)])
    x1 = np.array([-0.4, 0.0, 0.3, 0.0])
    e1 = run_episode(p, ctrl, 1, x1, goal, seed=1)
    assert np.array_equal(ctrl.mpc.reference[:, 0], e1.X[0]) and not np.array_equal(e1.X[0], e.X[0])
    plain = Controller(problem, make_mpc(problem, art.export_dir, "structured"), "structured")
    run_episode(problem, plain, 0, x0, goal, seed=0)
    assert plain.mpc.reference is None


def test_the_closed_loop_follows_the_path(small_arm):
    """On the arm's own equations (mode oracle) the closed loop keeps nearer the path than the
    same MPC heading for the goal alone, and ends at the goal."""
    problem, art, _ = small_arm
    p = replace(problem, ocp=replace(problem.ocp, approach_time=1.0))
    steps = round(1.0 / p.env.dt)
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    e = run_episode(p, Controller(p, make_mpc(p, art.export_dir, "oracle"), "oracle"), 0, x0, goal, seed=0)
    alone = run_episode(
        problem, Controller(problem, make_mpc(problem, art.export_dir, "oracle"), "oracle"), 0, x0, goal, seed=0
    )
    path = approach_reference(x0, e.goal, steps).T
    off = lambda ep: np.abs(ep.X[: steps + 1, 0::2] - path[:, 0::2]).mean()  # the angles
    assert off(e) < 0.5 * off(alone)
    assert e.success


@pytest.mark.parametrize(
    "value, message",
    [
        (0.0, "ocp.approach_time: expected a positive number, got 0.0"),
        ("soon", "ocp.approach_time: expected a number, got 'soon'"),
    ],
)
def test_a_bad_approach_time_is_one_line_naming_the_field(tmp_path, value, message):
    cfg = small_arm_config()
    cfg["ocp"]["approach_time"] = value
    with pytest.raises(ConfigError, match=message):
        load_problem(write_problem(tmp_path / "p.yaml", cfg))


def test_an_approach_with_an_episode_plan_is_rejected(tmp_path):
    cfg = small_arm_config()
    cfg["ocp"].update(approach_time=1.0, plan={"iterations": 5})
    with pytest.raises(ConfigError, match="ocp.approach_time: not with ocp.plan"):
        load_problem(write_problem(tmp_path / "p.yaml", cfg))
    cfg["ocp"].pop("plan")
    assert load_problem(write_problem(tmp_path / "p.yaml", cfg)).ocp.approach_time == 1.0
