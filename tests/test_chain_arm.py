"""The N-link chain (scaling studies): gymnasium API, and N = 2 is the two-link arm."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from snocp.plants.envs.chain_arm import ChainArmEnv
from snocp.plants.envs.two_link_arm import TwoLinkArmEnv


def test_registered_and_passes_check_env():
    env = gym.make("snocp/ChainArm-v0", n_links=4, dt=0.05)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (8,) and env.action_space.shape == (4,)
    env.close()


def test_two_links_behave_like_the_two_link_arm():
    chain, arm = ChainArmEnv(n_links=2), TwoLinkArmEnv()
    x = np.array([0.3, 0.5, -0.4, 0.2])
    chain.reset(options={"state": x})
    arm.reset(options={"state": x})
    for _ in range(10):
        chain.step(np.array([0.5, -0.3]))
        arm.step(np.array([0.5, -0.3]))
    assert np.max(np.abs(chain.state - arm.state)) < 1e-3
    assert np.max(np.abs(chain.state - x)) > 0.1  # and it moved
    chain.close()
    arm.close()


def test_joint_friction_gives_the_terminal_speed_and_torques_are_per_joint():
    """One link, constant torque tau against friction b: the speed settles at tau / b (3 rad/s
    here, time constant I / b = 0.83 s); per-joint limits shape the action box."""
    env = ChainArmEnv(n_links=1, max_torque=0.3, joint_damping=0.1, substeps=20, max_angle=100.0)
    env.reset(options={"state": np.zeros(2)})
    for _ in range(100):  # 5 s
        _, _, terminated, _, _ = env.step(np.array([0.3]))
        assert not terminated
    assert abs(env.state[1] - 3.0) < 0.03, env.state
    env.close()
    env = ChainArmEnv(n_links=3, max_torque=[4.0, 2.0, 1.0], joint_damping=[1.0, 0.5, 0.25])
    assert np.allclose(env.action_space.high, [4.0, 2.0, 1.0]) and np.allclose(env.action_space.low, [-4.0, -2.0, -1.0])
    env.close()


def test_the_casadi_equations_reproduce_pybullet_steps():
    """chain_arm.casadi_step (one substep of the chain's true equations) chained over
    the env's substeps gives PyBullet's step, with damping and per-joint torques."""
    from snocp.plants.envs.chain_arm import casadi_step

    n, dt, substeps, damping = 4, 0.05, 20, [2.0, 1.0, 0.5, 0.25]
    env = gym.make(
        "snocp/ChainArm-v0", n_links=n, dt=dt, substeps=substeps, max_torque=[6.0, 3.0, 1.5, 1.5], joint_damping=damping
    )
    sub = casadi_step(n, dt, substeps, damping)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.uniform(-0.8, 0.8, 2 * n)
        u = (rng.uniform(-1, 1, n) * [6.0, 3.0, 1.5, 1.5]).astype(np.float32).astype(np.float64)
        env.reset(options={"state": x})
        env.step(u.astype(np.float32))
        xk = x
        for _ in range(substeps):
            xk = np.array(sub(xk, u)[0]).ravel()
        assert np.abs(xk - x).max() > 0.05  # it moved
        np.testing.assert_allclose(xk, env.unwrapped.state, atol=1e-6)
    env.close()


def test_inverse_dynamics_gives_the_torques_back():
    """chain_arm.inverse_dynamics is the inverse of chain_arm.accelerations: the torques that
    produce an acceleration are those it was produced by, with damping and coupling."""
    from snocp.plants.envs.chain_arm import accelerations, inverse_dynamics

    n, damping = 5, [2.0, 1.0, 0.5, 0.25, 0.25]
    forward, inverse = accelerations(n, damping), inverse_dynamics(n, damping)
    rng = np.random.default_rng(4)
    for _ in range(3):
        q, qd, tau = rng.uniform(-1, 1, n), rng.uniform(-2, 2, n), rng.uniform(-3, 3, n)
        qdd = np.array(forward(q, qd, tau)).ravel()
        assert np.abs(qdd).max() > 0.1
        np.testing.assert_allclose(np.array(inverse(q, qd, qdd)).ravel(), tau, atol=1e-9)
