"""The plots draw what success means: checked on the matplotlib figures of synthetic episodes."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from snocp.problem import load_problem  # noqa: E402
from snocp.problem.modes import color as mode_color  # noqa: E402
from snocp.runs import plots  # noqa: E402
from snocp.runs.episode import Episode  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GOAL_GIDS = {"goal", "criterion", "cost_target", "band"}


@pytest.fixture(scope="module")
def car():
    return load_problem(ROOT / "problems" / "mountain_car.yaml")


@pytest.fixture(scope="module")
def arm():
    return load_problem(ROOT / "problems" / "arm_reach.yaml")


@pytest.fixture(scope="module")
def cartpole():
    return load_problem(ROOT / "problems" / "cartpole_swingup.yaml")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def episode(index: int, mode: str, x0, goal, steps: int, nu: int, success: bool = True, x_end=None) -> Episode:
    """A straight line from x0 to x_end (default: the goal), controls a ramp within +-1."""
    x0, goal = np.asarray(x0, float), np.asarray(goal, float)
    x_end = goal if x_end is None else np.asarray(x_end, float)
    s = np.linspace(0.0, 1.0, steps + 1)[:, None]
    X = x0 + s * (x_end - x0)
    U = np.tile(np.linspace(-1.0, 1.0, steps)[:, None], (1, nu))
    return Episode(index, mode, X[0], goal, X, U, [], False, success, 0.0, 0.0, 0.0)


def car_episodes(car, mode="structured", n=3):
    # Ends at the flag (0.45..0.47), as a terminated gymnasium episode does.
    return [
        episode(k, mode, [-0.5 - 0.02 * k, 0.0], car.task.goal_state, 80 + 5 * k, car.nu, x_end=[0.45 + 0.01 * k, 0.03])
        for k in range(n)
    ]


def arm_episodes(arm, mode="structured", n=3):
    goals = [[0.8, 0.0, -0.6, 0.0], [-1.2, 0.0, 0.4, 0.0], [0.3, 0.0, 1.3, 0.0]]
    return [
        episode(k, mode, [0.0, 0.5, 0.0, -0.5], goals[k], arm.evaluation.steps, arm.nu, success=k != 1)
        for k in range(n)
    ]


def lines(ax, gid):
    return [a for a in ax.get_lines() if a.get_gid() == gid]


def levels(ax, gids=GOAL_GIDS):
    """The y values of the horizontal goal-like lines of an axes."""
    out = []
    for a in ax.get_lines():
        if a.get_gid() in gids:
            y = np.asarray(a.get_ydata(), float)
            assert np.allclose(y, y[0])
            out.append(float(y[0]))
    return out


def goal_artists(ax):
    return [a for a in list(ax.get_lines()) + list(ax.collections) if a.get_gid() in GOAL_GIDS]


def assert_legends_outside(fig):
    fig.canvas.draw()
    assert fig.legends, "the figure has a legend"
    assert all(ax.get_legend() is None for ax in fig.axes), "no legend inside an axes"
    renderer = fig.canvas.get_renderer()
    for leg in fig.legends:
        box = leg.get_window_extent(renderer)
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent(renderer)), "the legend covers an axes"
        fb = fig.bbox
        assert fb.x0 - 1 <= box.x0 and box.x1 <= fb.x1 + 1 and fb.y0 - 1 <= box.y0, "the legend is in the figure"


# ----------------------------------------------------------------------------- mountain car
def test_success_lines(car, arm, cartpole):
    assert plots.success_lines(car) == {0: (pytest.approx(0.45), "flag (success)")}
    assert plots.success_lines(arm) == {}
    assert plots.success_lines(cartpole) == {}
    assert plots.success_lines(dataclasses.replace(car, plant=None)) == {}


def test_mountain_car_draws_the_flag_not_the_goal(car):
    assert car.task.goal_state[0] == 0.5
    fig = plots._state_figure(car_episodes(car), car, "car")
    pos, vel = fig.axes[0], fig.axes[1]
    assert [pytest.approx(0.45)] == levels(pos)
    assert [a.get_gid() for a in goal_artists(pos)] == ["criterion"]
    assert not any(math.isclose(y, 0.5) for y in levels(pos)), "no line at goal_state 0.5"
    assert goal_artists(vel) == [], "success does not ask for a velocity"
    assert any(t.get_text() == "flag (success)" for t in fig.legends[0].get_texts())
    assert "termination" in fig._suptitle.get_text()


def test_mountain_car_overlay_draws_the_flag(car):
    fig = plots._overlay_figure(
        {"structured": car_episodes(car, "structured")[0], "autodiff": car_episodes(car, "autodiff")[0]}, car, "car"
    )
    assert levels(fig.axes[0]) == [pytest.approx(0.45)]
    assert goal_artists(fig.axes[1]) == []
    assert_legends_outside(fig)


def test_terminated_without_criteria_draws_a_target(car):
    # No criterion from the env: the weighted goal entries as a "target"; velocity (zero weight) none.
    fig = plots._state_figure(car_episodes(car), car, "car", criteria={})
    assert levels(fig.axes[0]) == [pytest.approx(0.5)]
    assert goal_artists(fig.axes[1]) == []
    assert any("target" in t.get_text() for t in fig.legends[0].get_texts())


def test_criteria_argument_is_used(car):
    fig = plots._state_figure(car_episodes(car), car, "car", criteria={0: (0.3, "my line")})
    assert levels(fig.axes[0]) == [pytest.approx(0.3)]
    assert any(t.get_text() == "my line" for t in fig.legends[0].get_texts())


# ----------------------------------------------------------------------------- the arm
def test_arm_goal_lines_in_episode_colours(arm):
    eps = arm_episodes(arm)
    fig = plots._state_figure(eps, arm, "arm")
    for i in arm.task.goal_indices:  # the joint angles: one goal per episode
        ax = fig.axes[i]
        traj = {round(float(l.get_ydata()[-1]), 9): to_rgba(l.get_color()) for l in lines(ax, "state")}
        goals = lines(ax, "goal")
        assert len(goals) == len(eps)
        for e, g in zip(eps, goals):
            c = to_rgba(g.get_color())
            assert g.get_linestyle() == "--"
            assert c != to_rgba("black")
            state_line = [l for l in lines(ax, "state") if np.allclose(l.get_ydata(), e.X[:, i])]
            assert len(state_line) == 1 and to_rgba(state_line[0].get_color()) == c
            assert math.isclose(float(g.get_ydata()[0]), e.goal[i])
        assert len(traj) == len(eps)
        bands = [c for c in ax.collections if c.get_gid() == "band"]
        assert len(bands) == len(eps)
        for e, b in zip(eps, bands):  # goal +- tolerance
            ys = b.get_paths()[0].vertices[:, 1]
            tol = arm.evaluation.success.tolerance[i]
            assert ys.min() == pytest.approx(e.goal[i] - tol) and ys.max() == pytest.approx(e.goal[i] + tol)
    for i in (1, 3):  # velocities: the same goal 0 for all, drawn once
        assert levels(fig.axes[i], {"goal"}) == [pytest.approx(0.0)]


def test_arm_panels_controls_and_bounds(arm):
    eps = arm_episodes(arm)
    fig = plots._state_figure(eps, arm, "arm")
    xs, us, time_label = plots.labels_of(arm)
    assert len(fig.axes) == arm.nx + arm.nu
    assert [ax.get_ylabel() for ax in fig.axes] == xs + us
    assert fig.axes[-1].get_xlabel() == time_label == "time [s]"
    for j, ax in enumerate(fig.axes[arm.nx :]):
        assert sorted(levels(ax, {"u_bound"})) == [pytest.approx(arm.ocp.u_lower[j]), pytest.approx(arm.ocp.u_upper[j])]
        for b in lines(ax, "u_bound"):
            assert b.get_linewidth() < 1.0
            r, g, bl, _ = to_rgba(b.get_color())
            assert r == g == bl  # grey
        controls = lines(ax, "control")
        assert len(controls) == len(eps)
        assert controls[0].get_drawstyle() == "steps-post"
    for ax in fig.axes[: arm.nx]:
        assert lines(ax, "u_bound") == []
    t = fig.axes[0].get_lines()[0].get_xdata()
    assert t[1] - t[0] == pytest.approx(arm.env.dt)
    assert_legends_outside(fig)


def test_overlay_mode_colours_and_panels(arm):
    by_mode = {m: arm_episodes(arm, m)[0] for m in ("structured", "autodiff", "oracle")}
    fig = plots._overlay_figure(by_mode, arm, "arm")
    assert len(fig.axes) == arm.nx + arm.nu
    for ax in fig.axes:
        cols = [to_rgba(l.get_color()) for l in lines(ax, "state") + lines(ax, "control")]
        assert cols == [to_rgba(mode_color(m)) for m in by_mode]
    for j, ax in enumerate(fig.axes[arm.nx :]):
        assert sorted(levels(ax, {"u_bound"})) == [pytest.approx(arm.ocp.u_lower[j]), pytest.approx(arm.ocp.u_upper[j])]
    assert levels(fig.axes[0], {"goal"}) == [pytest.approx(0.8)]
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"structured (ok)", "autodiff (ok)", "oracle (ok)"} <= set(texts)
    assert_legends_outside(fig)


# ----------------------------------------------------------------------------- the cart-pole
def test_unchecked_entries(cartpole):
    eps = [episode(k, "structured", [0.0, 0.0, 0.0, 0.0], cartpole.task.goal_state, 40, 1) for k in range(2)]
    fig = plots._state_figure(eps, cartpole, "cp")
    # x, x_dot: unchecked (tolerance inf) but weighted: a dotted cost target, no band.
    for i in (0, 1):
        assert [a.get_gid() for a in goal_artists(fig.axes[i])] == ["cost_target"]
    assert {a.get_gid() for a in goal_artists(fig.axes[2])} == {"goal", "band"}
    assert any(p.get_gid() == "hold_window" for p in fig.axes[2].patches)
    # Unchecked and zero weight: nothing at all.
    Q = (0.0,) + cartpole.ocp.Q[1:]
    Qt = (0.0,) + cartpole.ocp.Q_terminal[1:]
    p = dataclasses.replace(cartpole, ocp=dataclasses.replace(cartpole.ocp, Q=Q, Q_terminal=Qt))
    fig = plots._state_figure(eps, p, "cp")
    assert goal_artists(fig.axes[0]) == []
    assert [a.get_gid() for a in goal_artists(fig.axes[1])] == ["cost_target"]


def test_angle_goal_drawn_where_the_data_reaches_it(cartpole):
    up = episode(0, "structured", [0.0] * 4, cartpole.task.goal_state, 40, 1)
    down = episode(1, "structured", [0.0] * 4, cartpole.task.goal_state, 40, 1, x_end=[0, 0, -math.pi, 0])
    fig = plots._state_figure([up, down], cartpole, "cp")
    assert sorted(levels(fig.axes[2], {"goal"})) == [pytest.approx(-math.pi), pytest.approx(math.pi)]
    fig = plots._state_figure([up], cartpole, "cp")
    assert levels(fig.axes[2], {"goal"}) == [pytest.approx(math.pi)]


# ----------------------------------------------------------------------------- files
def test_write_pngs(tmp_path, car):
    eps = car_episodes(car, n=2)
    results = {"structured": eps, "autodiff": [dataclasses.replace(e, mode="autodiff") for e in eps]}
    paths = plots.write(tmp_path, results, car)
    assert [x.name for x in paths] == ["states_structured.png", "states_autodiff.png", "states_overlay.png"]
    for x in paths:
        assert x.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    one = tmp_path / "one"
    one.mkdir()
    assert [x.name for x in plots.write(one, {"structured": eps}, car)] == ["states_structured.png"]
    assert plt.get_fignums() == [], "saved figures are closed"
