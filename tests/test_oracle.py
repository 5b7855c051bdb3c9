"""The oracle's closed-form dynamics agree with the plants themselves."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from snocp.envs.two_link_arm import TwoLinkArmEnv
from snocp.oracle import true_dynamics


def test_arm_oracle_matches_pybullet():
    env = TwoLinkArmEnv()
    f = true_dynamics("snocp/TwoLinkArm-v0")
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, tau = rng.uniform(-2, 2, 4), rng.uniform(-1.5, 1.5, 2)
        q, qd = x[[0, 2]], x[[1, 3]]
        qdd = np.linalg.solve(env.mass_matrix(q), tau - env.bias_torque(q, qd))
        xdot = np.array(f(x, tau)).ravel()
        assert np.allclose(xdot[[1, 3]], qdd, rtol=1e-3, atol=1e-4)
        assert np.allclose(xdot[[0, 2]], qd)
    env.close()


def test_cartpole_oracle_matches_the_env_vector_field():
    from snocp.envs.cartpole_swingup import dynamics

    f = true_dynamics("snocp/CartPoleSwingUp-v0")
    x, u = np.array([0.3, -0.2, 1.1, 0.7]), np.array([2.5])
    assert np.allclose(np.array(f(x, u)).ravel(), dynamics(x, u))


def test_mountain_car_oracle_reproduces_one_gymnasium_step():
    env = gym.make("MountainCarContinuous-v0")
    env.reset(seed=0)
    env.unwrapped.state = np.array([-0.3, 0.01])
    obs, *_ = env.step(np.array([0.6], dtype=np.float32))
    x_next = np.array([-0.3, 0.01]) + np.array(true_dynamics("MountainCarContinuous-v0")([-0.3, 0.01], [0.6])).ravel()
    assert np.allclose(obs, x_next, atol=1e-6)
    env.close()


def test_one_step_oracles_reproduce_the_plant_step():
    """With dt, the oracle's Euler step is the plant's own step (cart-pole RK4, arm PyBullet)."""
    from snocp.envs.cartpole_swingup import CartPoleSwingUpEnv

    env = CartPoleSwingUpEnv(dt=0.05, substeps=4)
    x0, u = np.array([0.1, 0.5, 2.0, -3.0]), np.array([4.0])
    env.reset(options={"state": x0})
    env.step(u.astype(np.float32))
    f = true_dynamics("snocp/CartPoleSwingUp-v0", 0.05, 4)
    assert np.allclose(x0 + 0.05 * np.array(f(x0, u)).ravel(), env.state, atol=1e-9)

    arm = TwoLinkArmEnv(dt=0.05, substeps=5)
    x0, tau = np.array([0.3, 1.0, -0.4, -2.0]), np.array([0.8, -0.5])
    arm.reset(options={"state": x0})
    arm.step(tau)
    g = true_dynamics("snocp/TwoLinkArm-v0", 0.05, 5)
    assert np.allclose(x0 + 0.05 * np.array(g(x0, tau)).ravel(), arm.state, atol=2e-3)
    arm.close()
