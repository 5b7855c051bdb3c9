"""The PyBullet two-link arm: gymnasium API, torques act, the dynamics match the rigid-body formulas."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from snocp.plants.envs.two_link_arm import TwoLinkArmEnv

M_LINK, L, LC, I = 1.0, 0.5, 0.25, 1.0 * 0.5**2 / 12


def analytic_mass_matrix(q2: float) -> np.ndarray:
    m11 = 2 * I + M_LINK * LC**2 + M_LINK * (L**2 + LC**2 + 2 * L * LC * np.cos(q2))
    m12 = I + M_LINK * (LC**2 + L * LC * np.cos(q2))
    m22 = I + M_LINK * LC**2
    return np.array([[m11, m12], [m12, m22]])


def test_registered_and_passes_check_env():
    env = gym.make("snocp/TwoLinkArm-v0", dt=0.05)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_mass_matrix_matches_formula():
    env = TwoLinkArmEnv()
    for q2 in (0.0, 0.7, -1.9):
        assert np.allclose(env.mass_matrix([0.3, q2]), analytic_mass_matrix(q2), atol=1e-4)
    env.close()


def test_torque_produces_the_predicted_acceleration():
    """From rest, qdd = M^-1 tau: one short step matches it (motors disabled, no gravity in the plane)."""
    env = TwoLinkArmEnv(dt=0.01, substeps=10)
    q = np.array([0.2, 0.0, 0.9, 0.0])
    env.reset(options={"state": q})
    tau = np.array([0.6, -0.3])
    env.step(tau)
    qd = env.state[[1, 3]]
    expected = np.linalg.solve(analytic_mass_matrix(0.9), tau) * 0.01
    assert np.allclose(qd, expected, rtol=0.03, atol=1e-4), (qd, expected)
    env.close()


def test_zero_torque_at_rest_stays_at_rest():
    env = TwoLinkArmEnv()
    env.reset(options={"state": [0.5, 0.0, -0.7, 0.0]})
    for _ in range(40):
        env.step(np.zeros(2))
    assert np.allclose(env.state, [0.5, 0.0, -0.7, 0.0], atol=1e-6)
    env.close()


def test_speed_limit_terminates_and_reset_is_exact():
    env = TwoLinkArmEnv(max_speed=2.0)
    obs, _ = env.reset(options={"state": [0.0, 1.9, 0.0, 0.0]})
    assert np.allclose(obs, [0.0, 1.9, 0.0, 0.0])
    terminated = False
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.array([1.5, 0.0]))
        if terminated:
            break
    assert terminated and info["unsafe"]
    env.close()


def test_step_limit_is_gymnasiums_time_limit():
    from snocp.plants.setup import make_env

    env = make_env("snocp/TwoLinkArm-v0", 0.05, {"max_episode_steps": 3})
    env.reset(seed=0)
    flags = [env.step(np.zeros(2))[3] for _ in range(3)]
    assert flags == [False, False, True]
    env.close()
    raw = TwoLinkArmEnv()
    raw.reset(seed=0)
    assert not any(raw.step(np.zeros(2))[3] for _ in range(600))  # the env itself never truncates
    raw.close()
