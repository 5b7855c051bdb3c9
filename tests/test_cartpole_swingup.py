"""The cart-pole swing-up plant: gymnasium API, equilibria, signs, integration accuracy, limits."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import snocp  # noqa: F401  (registers snocp's gymnasium ids)
from snocp.plants.envs.cartpole_swingup import GRAVITY, LENGTH, PLANT, CartPoleSwingUpEnv, dynamics
from snocp.plants.setup import make_env

ENV_ID = "snocp/CartPoleSwingUp-v0"
G, L = GRAVITY, LENGTH
OMEGA = math.sqrt(G / L)  # small-oscillation frequency about either equilibrium


def make(**kwargs) -> CartPoleSwingUpEnv:
    kwargs.setdefault("dt", 0.02)
    return gym.make(ENV_ID, **kwargs).unwrapped


def start(env: CartPoleSwingUpEnv, state) -> None:
    env.reset(seed=0, options={"state": np.asarray(state, dtype=np.float64)})


def run(env: CartPoleSwingUpEnv, u: float, steps: int) -> np.ndarray:
    """Apply a constant u for ``steps`` steps (none may end the episode); the float64 states."""
    states = []
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(np.array([u], dtype=np.float32))
        assert not (terminated or truncated)
        states.append(env.state)
    return np.array(states)


def test_constants_are_gymnasium_cartpole_values():
    assert (G, L) == (9.8, 0.5)
    env = make()
    assert env.x_threshold == 2.4 and env.dt == 0.02
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert env.action_space.high[0] == pytest.approx(env.max_accel)


def test_made_with_dt_and_kwargs_through_make_env():
    env = make_env(ENV_ID, 0.05, {"substeps": 2, "max_accel": 7.0}).unwrapped
    assert isinstance(env, CartPoleSwingUpEnv)
    assert (env.dt, env.substeps, env.max_accel) == (0.05, 2, 7.0)


def test_passes_gymnasium_env_checker():
    env = make()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # The action box is in m/s^2, not normalized to [-1, 1]; every other warning (an
    # observation outside its space, a non-float32 observation, ...) is a defect.
    others = [str(w.message) for w in caught if "normalized" not in str(w.message)]
    assert others == []


def test_hanging_down_at_rest_is_an_equilibrium():
    env = CartPoleSwingUpEnv(dt=0.02)
    for x0 in ([0.0, 0.0, 0.0, 0.0], [1.3, 0.0, 0.0, 0.0]):  # anywhere on the track
        start(env, x0)
        X = run(env, 0.0, 500)
        # sin(0) = 0 exactly, so nothing may move at all.
        np.testing.assert_array_equal(X[-1], x0)


def test_upright_is_an_unstable_equilibrium():
    env = make()
    start(env, [0.0, 0.0, math.pi, 0.0])
    X = run(env, 0.0, 50)
    # Only the float rounding of sin(pi) ~ 1.2e-16 can move it, amplified by cosh(omega t).
    assert np.max(np.abs(X[:, 2] - math.pi)) < 1e-12 and np.max(np.abs(X[:, 3])) < 1e-12

    d0 = 1e-3
    start(env, [0.0, 0.0, math.pi + d0, 0.0])
    X = run(env, 0.0, 50)  # 1 s
    d = X[:, 2] - math.pi
    assert np.all(np.diff(d) > 0)  # falls away from upright, monotonically, to the side it leans
    # Linearized about upright: d'' = +(g / l) d, so d(t) = d0 cosh(omega t); at t = 1 s that
    # is 42 d0 = 0.042 rad, where sin(d) differs from d by 0.03 %: 1 % covers the nonlinearity.
    assert d[-1] == pytest.approx(d0 * math.cosh(OMEGA * 1.0), rel=1e-2)


@pytest.mark.parametrize("theta", [0.3, -0.3, 2.0])
def test_gravity_pulls_the_pole_toward_hanging(theta):
    f = dynamics([0.0, 0.0, theta, 0.0], [0.0])
    assert f[3] == pytest.approx(-G * math.sin(theta) / L, abs=1e-12)
    assert np.sign(f[3]) == -np.sign(theta)  # back toward theta = 0
    env = make()
    start(env, [0.0, 0.0, theta, 0.0])
    env.step(np.array([0.0], dtype=np.float32))
    x = env.state
    assert abs(x[2]) < abs(theta) and np.sign(x[3]) == -np.sign(theta)
    assert x[0] == 0.0 and x[1] == 0.0  # u = 0 leaves the cart alone


def test_positive_cart_acceleration_swings_the_pole_backward():
    u = 2.0
    # At theta = 0: theta_ddot = -(u cos 0 + g sin 0) / l = -u / l, and x_ddot = u.
    np.testing.assert_allclose(dynamics([0.0, 0.0, 0.0, 0.0], [u]), [0.0, u, 0.0, -u / L], atol=1e-15)
    env = make()
    start(env, [0.0, 0.0, 0.0, 0.0])
    env.step(np.array([u], dtype=np.float32))
    x, dt = env.state, env.dt
    assert x[1] == pytest.approx(u * dt, abs=1e-12) and x[0] == pytest.approx(0.5 * u * dt**2, abs=1e-12)
    assert x[3] < 0 and x[2] < 0
    # theta stays tiny (about -8e-4 rad) over one step, so the small-swing solution from rest,
    # theta_dot = -(u / g) omega sin(omega dt) = -(u / l) dt (1 - (omega dt)^2 / 6 + ...), holds
    # to (omega dt)^4 / 120 ~ 5e-7 (the restoring term alone is (omega dt)^2 / 6 = 0.13 %).
    assert x[3] == pytest.approx(-u / L * dt * (1 - (OMEGA * dt) ** 2 / 6), rel=1e-5)


@pytest.mark.parametrize(
    "theta, u, expected",
    [
        (math.pi, 2.0, +2.0 / 0.5),  # upright: cos = -1, pushes forward
        (math.pi / 2, 3.0, -9.8 / 0.5),  # horizontal: u has no effect
        (math.pi / 3, 3.0, -(3.0 * 0.5 + 9.8 * math.sqrt(3) / 2) / 0.5),
        (-2 * math.pi / 3, -4.0, -(-4.0 * -0.5 + 9.8 * -math.sqrt(3) / 2) / 0.5),
    ],
)
def test_vector_field_matches_hand_values(theta, u, expected):
    f = dynamics([0.7, -1.2, theta, 0.4], [u])
    np.testing.assert_allclose(f, [-1.2, u, 0.4, expected], rtol=0, atol=1e-12)


def test_one_step_matches_a_fine_euler_integration():
    x0, u, dt = np.array([0.3, -0.5, 2.0, 1.5]), float(np.float32(3.7)), 0.02
    env = make(dt=dt, substeps=4)
    start(env, x0)
    obs, *_ = env.step(np.array([u], dtype=np.float32))
    # Reference: explicit Euler with n steps of h = dt / n. Its global error is bounded by
    # h M (e^{K dt} - 1) / (2 K) ~ h M dt / 2, with M = max |x''| ~ |d/dt theta_ddot| =
    # |(u sin - g cos) theta_dot / l| < 60 along this step: 1e-6 * 60 * 0.02 / 2 = 6e-7.
    # RK4 with 4 substeps has error ~ (dt / 4)^4 * |f^(5)| / 120, orders smaller. Hence 5e-6;
    # a wrong sign or constant in the dynamics moves the step by more than 1e-3.
    n = 20_000
    h, x = dt / n, x0.copy()
    for _ in range(n):
        x = x + h * dynamics(x, [u])
    np.testing.assert_allclose(env.state, x, rtol=0, atol=5e-6)
    assert np.max(np.abs(env.state - x0)) > 1e-2  # the step did move the state
    np.testing.assert_allclose(obs, env.state.astype(np.float32), rtol=0, atol=0)


def test_small_swing_matches_the_linearized_closed_form():
    # Hanging down with small theta and constant u: theta'' = -(u + g theta) / l + O(theta^2 u,
    # theta^3), solved by theta(t) = -u/g + (theta0 + u/g) cos(w t) + theta_dot0 / w sin(w t)
    # and x(t) = x0 + x_dot0 t + u t^2 / 2. With |theta| < 3e-3 the neglected terms are below
    # 1e-7 rad/s^2, i.e. < 1e-8 rad over 0.5 s; a 0.1 % error in g / l would give 3e-6.
    x0, u, dt = np.array([0.1, 0.2, 1e-3, -2e-3]), 2.0**-7, 0.05  # u exact in float32
    env = make(dt=dt, substeps=4)
    start(env, x0)
    X = run(env, u, 10)
    t = dt * np.arange(1, 11)
    theta = -u / G + (x0[2] + u / G) * np.cos(OMEGA * t) + x0[3] / OMEGA * np.sin(OMEGA * t)
    theta_dot = -(x0[2] + u / G) * OMEGA * np.sin(OMEGA * t) + x0[3] * np.cos(OMEGA * t)
    np.testing.assert_allclose(X[:, 2], theta, rtol=0, atol=1e-7)
    np.testing.assert_allclose(X[:, 3], theta_dot, rtol=0, atol=1e-6)
    np.testing.assert_allclose(X[:, 0], x0[0] + x0[1] * t + 0.5 * u * t**2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X[:, 1], x0[1] + u * t, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "x0, u", [([2.39, 2.0, 0.0, 0.0], 0.0), ([-2.39, -2.0, 0.0, 0.0], 0.0), ([2.399, 0.0, 0.0, 0.0], 10.0)]
)
def test_leaving_the_track_terminates(x0, u):
    env = make()
    start(env, x0)
    obs, _, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
    assert abs(env.state[0]) > 2.4
    assert terminated and not truncated and info["off_track"]
    assert env.observation_space.contains(obs)


def test_staying_on_the_track_does_not_terminate():
    env = make()
    start(env, [2.3, 0.0, 0.0, 0.0])
    _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
    assert not terminated


@pytest.mark.parametrize(
    "x0, u",
    [
        ([0.0, 9.99, 0.0, 0.0], 10.0),  # cart speed
        ([0.0, 0.0, -math.pi / 2, 14.99], 0.0),
    ],
)  # pole speed
def test_speed_limits_terminate(x0, u):
    env = make()
    start(env, x0)
    _, _, terminated, _, info = env.step(np.array([u], dtype=np.float32))
    assert terminated and info["unsafe"] and not info["off_track"]


def test_the_time_limit_is_gymnasiums_wrapper_not_the_env():
    """gymnasium's convention: the env never truncates; gymnasium.make's TimeLimit does, with the
    problem file's env.kwargs.max_episode_steps (500 by default)."""
    raw = CartPoleSwingUpEnv(dt=0.02)
    start(raw, [0.0, 0.0, 0.0, 0.0])
    assert not any(raw.step(np.array([0.0], dtype=np.float32))[3] for _ in range(600))
    assert make_env(ENV_ID, 0.02).spec.max_episode_steps == 500
    env = make_env(ENV_ID, 0.02, {"max_episode_steps": 3})
    for _ in range(2):  # reset restarts the count
        env.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
        flags = [env.step(np.array([0.0], dtype=np.float32))[2:4] for _ in range(3)]
        assert flags == [(False, False), (False, False), (False, True)]


def test_action_is_clipped_to_the_box():
    env = make()
    results = []
    for u in (100.0, 10.0):
        start(env, [0.0, 0.0, 0.5, 0.0])
        env.step(np.array([u], dtype=np.float32))
        results.append(env.state)
    np.testing.assert_array_equal(results[0], results[1])
    assert results[0][1] == pytest.approx(10.0 * env.dt)


def test_reset_with_a_state_is_exact():
    env = make()
    x0 = np.array([0.123456789012345, -1.1, 3.3, 0.7])
    obs, info = env.reset(seed=3, options={"state": x0})
    assert info == {}
    assert env.state.dtype == np.float64 and env.state.shape == (4,)
    np.testing.assert_array_equal(env.state, x0)
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs, x0.astype(np.float32))


def test_default_reset_hangs_down_with_small_seeded_noise():
    env = make()
    starts = np.array([env.reset(seed=s)[0] for s in range(50)])
    assert np.all(np.abs(starts) <= 0.05) and np.std(starts[:, 2]) > 0.01
    np.testing.assert_array_equal(env.reset(seed=7)[0], env.reset(seed=7)[0])


def test_casadi_vector_field_is_the_numpy_one_and_its_jacobian_matches_central_differences():
    import casadi as ca

    f = PLANT.dynamics(4, 1)
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    jac = ca.Function("J", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(20):
        x0 = rng.uniform([-2, -3, -2 * math.pi, -8], [2, 3, 2 * math.pi, 8])
        u0 = rng.uniform(-10, 10, size=1)
        np.testing.assert_allclose(np.array(f(x0, u0)).ravel(), dynamics(x0, u0), rtol=1e-12, atol=1e-12)
        A, B = (np.array(M) for M in jac(x0, u0))
        A_fd = np.stack(
            [(dynamics(x0 + eps * e, u0) - dynamics(x0 - eps * e, u0)) / (2 * eps) for e in np.eye(4)], axis=1
        )
        B_fd = ((dynamics(x0, u0 + eps) - dynamics(x0, u0 - eps)) / (2 * eps))[:, None]
        np.testing.assert_allclose(A, A_fd, rtol=0, atol=1e-6)
        np.testing.assert_allclose(B, B_fd, rtol=0, atol=1e-6)
        assert A[3, 2] != 0.0 and B[3, 0] != 0.0


def test_dynamics_broadcast_over_batches():
    rng = np.random.default_rng(1)
    X, U = rng.normal(size=(5, 4)), rng.normal(size=(5, 1))
    F = dynamics(X, U)
    assert F.shape == (5, 4)
    for i in range(5):
        np.testing.assert_array_equal(F[i], dynamics(X[i], U[i]))


def test_short_mpc_run_balances_on_the_oracle_and_runs_on_a_small_learned_model(tmp_path):
    """MPC smoke test: from a slightly tilted upright state the oracle MPC (true equations, same
    OCP) keeps the pole up; the learned modes on a small model solve (few fallbacks) and return
    finite, bounded controls."""
    import copy
    from pathlib import Path

    import yaml

    from snocp.control.factory import make_mpc
    from snocp.problem import load_problem
    from snocp.runs.controller import Controller
    from snocp.runs.episode import run_episode
    from snocp.runs.pipeline import build

    root = Path(__file__).resolve().parents[1]
    cfg = copy.deepcopy(yaml.safe_load((root / "problems" / "cartpole_swingup.yaml").read_text()))
    cfg["name"] = "cartpole_small"
    cfg["data"].update(trajectories=40, max_steps=60)
    cfg["train"].update(epochs=5)
    cfg["model"]["hidden"] = [16, 16]
    cfg["ocp"]["horizon"] = 15
    cfg["structured"].update(first_iterations=3, sqp_iterations=2)
    cfg["evaluation"].update(episodes=1, steps=20)
    path = tmp_path / "cp.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    problem = load_problem(path)
    art = build(problem, tmp_path / "r", progress=False)
    x0 = np.array([0.0, 0.0, np.pi - 0.15, 0.0])
    oracle = Controller(problem, make_mpc(problem, art.export_dir, "oracle"), "oracle")
    ep = run_episode(problem, oracle, 0, x0, None, 0)
    assert not ep.terminated and np.all(np.abs(ep.X[:, 2] - np.pi) < 0.3)
    assert abs(ep.X[-1, 2] - np.pi) < 0.05  # balanced, the tilt removed
    for mode in ("structured", "autodiff"):
        ctrl = Controller(problem, make_mpc(problem, art.export_dir, mode), mode)
        ep = run_episode(problem, ctrl, 0, x0, None, 0)
        assert len(ep.records) >= 1 and np.all(np.isfinite(ep.U))
        assert np.all(np.abs(ep.U) <= 10.0 + 1e-9)
        assert sum(r.fallback for r in ep.records) <= len(ep.records) // 4, mode  # mostly real solves
