"""The plants' true dynamics (``Plant.dynamics``, ``factory.true_dynamics``) agree with the plants themselves."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from snocp.control.factory import has_oracle, true_dynamics
from snocp.plants.envs.two_link_arm import TwoLinkArmEnv
from snocp.plants.plant import Plant
from snocp.plants.registry import get_plant
from snocp.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
ARM, CARTPOLE, MOUNTAIN_CAR = "snocp/TwoLinkArm-v0", "snocp/CartPoleSwingUp-v0", "MountainCarContinuous-v0"


def _eval(f, x, u) -> np.ndarray:
    return np.array(f(x, u)).ravel()


def test_arm_vector_field_matches_pybullets_mass_matrix_and_inverse_dynamics():
    env = TwoLinkArmEnv()
    f = get_plant(ARM).dynamics(4, 2)
    rng = np.random.default_rng(0)
    try:
        for _ in range(5):
            x, tau = rng.uniform(-2, 2, 4), rng.uniform(-1.5, 1.5, 2)
            q, qd = x[[0, 2]], x[[1, 3]]
            qdd = np.linalg.solve(env.mass_matrix(q), tau - env.bias_torque(q, qd))
            xdot = _eval(f, x, tau)
            np.testing.assert_allclose(xdot[[1, 3]], qdd, rtol=1e-3, atol=1e-4)
            np.testing.assert_allclose(xdot[[0, 2]], qd)
    finally:
        env.close()


def test_cartpole_vector_field_matches_the_env_vector_field():
    from snocp.plants.envs.cartpole_swingup import dynamics

    f = get_plant(CARTPOLE).dynamics(4, 1)
    rng = np.random.default_rng(1)
    for _ in range(4):
        x, u = rng.uniform(-3, 3, 4), rng.uniform(-10, 10, 1)
        np.testing.assert_allclose(_eval(f, x, u), dynamics(x, u), rtol=1e-12, atol=1e-12)


def test_mountain_car_one_step_reproduces_one_gymnasium_step():
    problem = load_problem(ROOT / "problems" / "mountain_car.yaml")
    assert problem.env.dt == 1.0
    f = true_dynamics(problem, problem.env.dt)
    env = gym.make(MOUNTAIN_CAR)
    try:
        for x0, a in (([-0.3, 0.01], 0.6), ([-0.9, -0.02], -1.0), ([0.1, 0.03], 0.2)):  # away from every clip
            env.reset(seed=0)
            env.unwrapped.state = np.array(x0)
            obs, *_ = env.step(np.array([a], dtype=np.float32))
            np.testing.assert_allclose(obs, np.array(x0) + _eval(f, x0, [a]), atol=1e-6)
    finally:
        env.close()
    # dt = 1 and an Euler step: the one-step map is the vector field itself
    x, u = np.array([-0.5, 0.02]), np.array([0.4])
    np.testing.assert_allclose(_eval(true_dynamics(problem), x, u), _eval(f, x, u), atol=1e-15)


def test_one_step_maps_reproduce_the_plant_step():
    """With dt, the one-step quotient's Euler step is the plant's own step (cart-pole RK4, arm PyBullet)."""
    from snocp.plants.envs.cartpole_swingup import CartPoleSwingUpEnv

    env = CartPoleSwingUpEnv(dt=0.05, substeps=4)
    x0, u = np.array([0.1, 0.5, 2.0, -3.0]), np.array([4.0])
    env.reset(options={"state": x0})
    env.step(u.astype(np.float32))
    f = get_plant(CARTPOLE).dynamics(4, 1, 0.05, {"substeps": 4})
    np.testing.assert_allclose(x0 + 0.05 * _eval(f, x0, u), env.state, atol=1e-9)
    env.close()

    arm = TwoLinkArmEnv(dt=0.05, substeps=5)
    x0, tau = np.array([0.3, 1.0, -0.4, -2.0]), np.array([0.8, -0.5])
    arm.reset(options={"state": x0})
    arm.step(tau)
    g = get_plant(ARM).dynamics(4, 2, 0.05, {"substeps": 5})
    np.testing.assert_allclose(x0 + 0.05 * _eval(g, x0, tau), arm.state, atol=2e-3)
    arm.close()


def test_true_dynamics_of_a_problem_uses_its_time_step_and_substeps():
    problem = load_problem(ROOT / "problems" / "cartpole_swingup.yaml")
    assert has_oracle(problem)
    env = problem.plant.make()
    x0, u = np.array([0.2, -0.4, 2.5, 1.0]), np.array([3.0])
    env.reset(options={"state": x0})
    env.step(u.astype(np.float32))
    f = true_dynamics(problem, problem.env.dt)
    np.testing.assert_allclose(x0 + problem.env.dt * _eval(f, x0, u), env.unwrapped.state, atol=1e-9)
    env.close()
    one = get_plant(CARTPOLE).dynamics(4, 1, problem.env.dt, {"substeps": 1})  # a different integration
    assert not np.allclose(_eval(one, x0, u), _eval(f, x0, u), atol=1e-6)


def test_a_plant_without_a_vector_field_has_no_dynamics():
    plant = Plant(id="test/OracleNoDyn-v0")
    assert not plant.has_dynamics
    with pytest.raises(ValueError, match="no true dynamics"):
        plant.dynamics(4, 1)


@pytest.mark.parametrize("n_links, damping", [(3, 0.0), (5, [0.3, 0.2, 0.1, 0.1, 0.05])])
def test_chain_true_dynamics_read_the_env_kwargs_and_reproduce_pybullets_step(n_links, damping):
    """The chain's vector field takes its kwargs (n_links, joint_damping) from the problem's env
    section, so the oracle of any chain comes from the registry; one step of it over dt is the
    PyBullet step to integration round-off."""
    from snocp.plants.envs.chain_arm import ChainArmEnv

    kwargs = {"n_links": n_links, "joint_damping": damping, "substeps": 4}
    dt, nx = 0.05, 2 * n_links
    f = get_plant("snocp/ChainArm-v0").dynamics(nx, n_links, dt, kwargs)
    env = ChainArmEnv(dt=dt, max_torque=2.0, **kwargs)
    rng = np.random.default_rng(2)
    try:
        for _ in range(3):
            x, u = rng.uniform(-0.8, 0.8, nx), rng.uniform(-2, 2, n_links).astype(np.float32)
            env.reset(options={"state": x})
            obs, *_ = env.step(u)
            predicted = x + dt * _eval(f, x, u.astype(np.float64))
            assert np.abs(obs - x).max() > 0.02  # it moved
            np.testing.assert_allclose(predicted, env.state, atol=1e-5)
    finally:
        env.close()
