"""The mountain car: gymnasium's own env behind the adapter, its dynamics, and a small MPC loop."""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
import yaml

from snocp.plants.envs.mountain_car import BOTTOM, MountainCarAdapter, true_step
from snocp.plants.setup import make_env
from tests.conftest import ROOT, write_problem

ZERO = np.zeros(1, dtype=np.float32)


@pytest.fixture
def env():
    e = make_env("MountainCarContinuous-v0", 1.0)
    yield e
    e.close()


# ------------------------------------------------------------------------------------------ the adapter
def test_plant_is_gymnasiums_own_env(env):
    assert isinstance(env, MountainCarAdapter)
    inner = env.unwrapped
    assert type(inner).__module__ == "gymnasium.envs.classic_control.continuous_mountain_car"
    assert type(inner).__name__ == "Continuous_MountainCarEnv"
    assert env.spec.max_episode_steps == 999  # gymnasium's TimeLimit is kept
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32


@pytest.mark.parametrize("x0", [[-1.1, 0.05], [0.3, -0.06], [-0.5236, 0.0], [0.6, 0.07]])
def test_reset_sets_the_start_state_exactly(env, x0):
    obs, _ = env.reset(seed=4, options={"state": x0})
    assert np.array_equal(env.state, np.array(x0, dtype=np.float64))
    assert env.state.dtype == np.float64
    assert np.array_equal(np.asarray(env.unwrapped.state, dtype=np.float64), np.array(x0))
    assert obs.dtype == np.float32 and np.array_equal(obs, np.array(x0, dtype=np.float32))


def test_reset_without_state_is_gymnasiums_reset(env):
    plain = gym.make("MountainCarContinuous-v0")
    for seed in (0, 7):
        obs, _ = env.reset(seed=seed)
        ref, _ = plain.reset(seed=seed)
        assert np.array_equal(obs, ref) and -0.6 <= obs[0] <= -0.4 and obs[1] == 0.0
    obs, _ = env.reset(seed=3, options={"low": -0.3, "high": -0.2})  # other options pass through
    assert -0.3 <= obs[0] <= -0.2
    obs, _ = env.reset(seed=3, options={"state": None})
    assert -0.6 <= obs[0] <= -0.4
    plain.close()


def test_reset_accepts_a_float32_observation_at_the_box_edge(env):
    edge = np.array([-1.2, 0.07], dtype=np.float32)  # float32(-1.2) < -1.2, float32(0.07) > 0.07
    obs, _ = env.reset(options={"state": edge})
    assert np.array_equal(obs, edge) and np.array_equal(env.state, edge.astype(np.float64))


@pytest.mark.parametrize("bad", [[0.0], [0.0, 0.0, 0.0], [np.nan, 0.0], [-1.3, 0.0], [0.0, 0.08]])
def test_reset_refuses_bad_start_states(env, bad):
    with pytest.raises(ValueError, match="options\\['state'\\]"):
        env.reset(options={"state": bad})


# ------------------------------------------------------------------------------------------ dynamics
def test_the_valley_bottom_is_an_equilibrium(env):
    """cos(3 x) = 0 at x = -pi/6: at rest there with zero force the car stays put."""
    assert BOTTOM == pytest.approx(-math.pi / 6)
    env.reset(options={"state": [BOTTOM, 0.0]})
    for _ in range(200):
        env.step(ZERO)
    assert np.allclose(env.state, [BOTTOM, 0.0], atol=1e-6)


@pytest.mark.parametrize("x", [-0.2, 0.3, -0.9, -1.1])
def test_gravity_pulls_towards_the_bottom(env, x):
    """With zero force the velocity change is -0.0025 cos(3x): leftwards right of -pi/6, else rightwards."""
    env.reset(options={"state": [x, 0.0]})
    env.step(ZERO)
    dv = env.state[1]
    assert np.sign(dv) == np.sign(-0.0025 * math.cos(3 * x)) == (-1 if x > BOTTOM else 1)
    assert dv == pytest.approx(-0.0025 * math.cos(3 * x), rel=1e-5)


def test_a_hand_computed_step(env):
    """From (0.1, -0.03) with force 0.5:
    v' = -0.03 + 0.0015 * 0.5 - 0.0025 * cos(0.3) = -0.03 + 0.00075 - 0.0023883412 = -0.0316383412,
    x' = 0.1 + v' = 0.0683616588; reward -0.1 * 0.5^2 = -0.025."""
    env.reset(options={"state": [0.1, -0.03]})
    obs, reward, terminated, truncated, _ = env.step(np.array([0.5], dtype=np.float32))
    assert np.allclose(env.state, [0.0683616588, -0.0316383412], atol=1e-7)
    assert reward == pytest.approx(-0.025) and not terminated and not truncated


def test_limits_wall_and_goal(env):
    env.reset(options={"state": [-1.19, -0.05]})  # into the left wall: stops dead
    env.step(ZERO)
    assert np.allclose(env.state, [-1.2, 0.0], atol=1e-6)
    env.reset(options={"state": [-0.52, 0.069]})  # speed is clipped at 0.07
    env.step(np.ones(1, dtype=np.float32))
    assert env.state[1] == pytest.approx(0.07, abs=1e-7)
    env.reset(options={"state": [0.44, 0.02]})  # the goal: x >= 0.45 terminates, +100
    _, reward, terminated, _, _ = env.step(np.array([0.5], dtype=np.float32))
    assert terminated and reward == pytest.approx(100.0 - 0.1 * 0.25)


def test_true_step_matches_the_env(env):
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform([-1.2, -0.07], [0.6, 0.07])
        a = rng.uniform(-1.2, 1.2)  # beyond the box: the force is clipped
        env.reset(options={"state": x})
        _, _, terminated, _, _ = env.step(np.array([a], dtype=np.float32))
        expected, done = true_step(x, a)
        assert np.allclose(env.state, expected, atol=1e-6), (x, a)
        assert terminated == done


# ------------------------------------------------------------------------------------------ MPC smoke test
def test_controller_drives_a_plain_gymnasium_env(tmp_path):
    """A tiny version of problems/mountain_car.yaml (little data, short training and horizon)."""
    import snocp

    cfg = copy.deepcopy(yaml.safe_load((ROOT / "problems" / "mountain_car.yaml").read_text()))
    cfg["name"] = "mountain_car_small"
    cfg["data"].update(trajectories=40, max_steps=100)
    # 10 epochs, not 5: on a 5-epoch model the structured mode's exact-tangent fallback
    # met QPs that hit IPOPT's iteration cap on 2 of 20 steps; from 10 epochs on, none do.
    cfg["train"].update(epochs=10)
    cfg["model"]["hidden"] = [16, 16]
    cfg["ocp"]["horizon"] = 20
    cfg["evaluation"].update(episodes=1, steps=20)
    path = write_problem(tmp_path / "mountain_car_small.yaml", cfg)
    ctrl = snocp.load_controller(path, mode="structured", results_dir=tmp_path / "r", progress=False)

    env = gym.make("MountainCarContinuous-v0")
    obs, _ = env.reset(seed=0)
    ctrl.reset()
    for _ in range(20):
        action = ctrl(obs)
        assert action.shape == (1,) and action.dtype == np.float32
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert len(ctrl.records) > 0
    assert not any(r.fallback for r in ctrl.records)  # every step solved
    assert all(r.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") for r in ctrl.records), [
        r.status for r in ctrl.records
    ]
    env.close()
