"""The double inverted pendulum on a cart: gymnasium API, the upright equilibrium and its
falling rate, energy, the CasADi equations, termination, and what makes it hard to learn:
random controls topple it within a fraction of its episodes."""

from __future__ import annotations

import math
import warnings

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import snocp  # noqa: F401  (registers snocp's gymnasium ids)
from snocp.plants.envs.double_pendulum_cart import GRAVITY, PLANT, DoublePendulumCartEnv, casadi_vector_field, dynamics
from snocp.problem import load_problem
from tests.conftest import ROOT

ENV_ID = "snocp/DoublePendulumCart-v0"


def make(**kwargs) -> DoublePendulumCartEnv:
    return gym.make(ENV_ID, **kwargs).unwrapped


def jacobian(x, u, **params) -> np.ndarray:
    eps = 1e-6
    return np.stack(
        [(dynamics(x + eps * e, u, **params) - dynamics(x - eps * e, u, **params)) / (2 * eps) for e in np.eye(6)], 1
    )


def test_passes_gymnasium_env_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(make(), skip_render_check=True)


def test_upright_at_rest_is_an_equilibrium_that_falls_at_the_closed_form_rate():
    """Equal masses and lengths, no friction: the linearisation about upright has the growth
    rates sqrt(g / l (2 +- sqrt 2)) (M theta'' = K theta with M = [[2l, l], [l, l]], K = diag(2g, g))."""
    x0 = np.zeros(6)
    assert np.allclose(dynamics(x0, [0.0]), 0.0)
    rates = np.sort(np.linalg.eigvals(jacobian(x0, [0.0], friction=0.0)).real)
    l = 0.5
    assert rates[-1] == pytest.approx(math.sqrt(GRAVITY / l * (2 + math.sqrt(2))), rel=1e-5)
    assert rates[-2] == pytest.approx(math.sqrt(GRAVITY / l * (2 - math.sqrt(2))), rel=1e-5)
    assert rates[-1] > 8.0  # the default plant: the falling mode doubles in under 0.1 s


def test_energy_is_conserved_without_friction_and_input():
    """Hanging-free swing about upright with u = 0 and no friction: T + V stays constant."""

    def energy(x, m1=1.0, m2=1.0, l1=0.5, l2=0.5):
        t1, t2, v, w1, w2 = x[1], x[2], x[3], x[4], x[5]
        p1 = np.array([v + l1 * np.cos(t1) * w1, -l1 * np.sin(t1) * w1])
        p2 = p1 + np.array([l2 * np.cos(t2) * w2, -l2 * np.sin(t2) * w2])
        return (
            0.5 * m1 * p1 @ p1
            + 0.5 * m2 * p2 @ p2
            + GRAVITY * (m1 * l1 * np.cos(t1) + m2 * (l1 * np.cos(t1) + l2 * np.cos(t2)))
        )

    env = make(friction=0.0, max_angle=10.0, max_speed=100.0)
    env.reset(options={"state": [0.0, 2.5, 3.0, 0.0, 0.5, -0.5]})
    e0 = energy(env.state)
    for _ in range(100):
        env.step(np.zeros(1, np.float32))
        assert energy(env.state) == pytest.approx(e0, abs=1e-4)


def test_casadi_vector_field_is_the_numpy_one_with_the_env_kwargs():
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 1)
    kwargs = {"m2": 0.5, "l1": 0.7, "friction": 0.05, "max_accel": 10.0}  # max_accel: not an equation's
    f = ca.Function("f", [x, u], [casadi_vector_field(x, u, kwargs)])
    rng = np.random.default_rng(0)
    for _ in range(5):
        xs, us = rng.normal(size=6), rng.normal(size=1)
        expected = dynamics(xs, us, m2=0.5, l1=0.7, friction=0.05)
        assert np.allclose(np.array(f(xs, us)).ravel(), expected, rtol=1e-12, atol=1e-12)
    assert PLANT.has_dynamics and PLANT.can_set_state


def test_a_fallen_rod_or_the_track_end_terminates_and_reset_is_exact():
    env = make()
    obs, _ = env.reset(options={"state": [0.0, 0.59, 0.0, 0.0, 2.0, 0.0]})
    assert np.allclose(obs, [0.0, 0.59, 0.0, 0.0, 2.0, 0.0], atol=1e-7)
    _, _, terminated, _, info = env.step(np.zeros(1, np.float32))
    assert terminated and info["fallen"]
    env.reset(options={"state": [2.39, 0.0, 0.0, 1.0, 0.0, 0.0]})
    _, _, terminated, _, info = env.step(np.zeros(1, np.float32))
    assert terminated and info["off_track"] and not info["fallen"]


def test_a_push_makes_the_rods_lean_back():
    """A positive cart acceleration from upright at rest tips both rods toward negative angles."""
    env = make()
    env.reset(options={"state": np.zeros(6)})
    env.step(np.array([5.0], np.float32))
    assert env.state[1] < 0 and env.state[4] < 0 and env.state[3] > 0


def test_random_controls_topple_it_within_a_small_part_of_an_episode():
    env = gym.make(ENV_ID)
    env.action_space.seed(0)
    lengths = []
    for seed in range(20):
        env.reset(seed=seed)
        n, done = 0, False
        while not done:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            n, done = n + 1, terminated or truncated
        lengths.append(n)
    assert np.median(lengths) < 50  # of 500 steps


def test_the_problem_file_loads_with_monotone_rounds():
    problem = load_problem(ROOT / "problems" / "double_pendulum_balance.yaml")
    assert problem.data.aggregation is not None and problem.data.aggregation.select == "monotone"
    assert problem.nx == 6 and problem.nu == 1


@pytest.mark.parametrize(
    "make_env, field, n",
    [
        (lambda: make(m2=0.5, friction=0.05), lambda x, u: dynamics(x, u, m2=0.5, friction=0.05), 6),
        (lambda: gym.make("snocp/CartPoleSwingUp-v0").unwrapped, None, 4),
    ],
    ids=["double_pendulum", "cartpole"],
)
def test_the_envs_float_step_is_rk4_on_the_numpy_vector_field(make_env, field, n):
    """The env steps in Python floats (plant.rk4_floats); the same arithmetic as plant.rk4 on the
    numpy vector field, over random controls beyond the box (clipped) and in float32 and float64."""
    from snocp.plants.envs import cartpole_swingup
    from snocp.plants.plant import rk4

    field = field or cartpole_swingup.dynamics
    env, rng = make_env(), np.random.default_rng(0)
    for episode in range(20):
        env.reset(seed=episode)
        for _ in range(60):
            x = env.state
            action = rng.uniform(-30, 30, size=1).astype(np.float32 if episode % 2 else np.float64)
            u = np.clip(np.asarray(action, dtype=np.float64), -env.max_accel, env.max_accel)
            expected = rk4(field, x, u, env.dt, env.substeps)
            *_, terminated, _, _ = env.step(action)
            assert env.state.shape == (n,)
            np.testing.assert_allclose(env.state, expected, rtol=1e-12, atol=1e-12)
            if terminated:
                break
