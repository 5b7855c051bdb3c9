"""Random-control data collection: trajectories of (x, u, xdot) from a real plant.

As in the paper, controls are drawn uniformly from the action box at every step (or, with
``hold_steps`` k > 1, every k steps and held in between: slower excitation reaches the larger
speeds a controller drives a heavy joint to) and each trajectory ends after ``max_steps``
steps or when the plant terminates (a boundary or safety violation). ``xdot`` is the finite
difference of consecutive states, ``(x_next - x) / dt``: the paper's ``(x(t) - x(t-1)) / dt``
with ``u`` the control applied between the two states, which is what an explicit Euler step of
the model reproduces.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from snocp.data.dataset import Dataset
from snocp.util.progress import bar as progress_bar


def plant_state(env: gym.Env, obs: np.ndarray) -> np.ndarray:
    """The plant's state in float64 where the env exposes it, else the observation."""
    state = getattr(env.unwrapped, "state", None)
    if state is not None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape == np.shape(obs):
            return state
    return np.asarray(obs, dtype=np.float64).reshape(-1)


def control_box(env: gym.Env, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The env's action box shrunk about its centre to ``scale`` of its half-width (1: the box)."""
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    if scale == 1.0:
        return low, high
    mid, half = 0.5 * (low + high), 0.5 * (high - low)
    return mid - scale * half, mid + scale * half


def collect(
    make_env: Callable[[], gym.Env],
    dt: float,
    trajectories: int,
    max_steps: int,
    seed: int,
    start_low: tuple | None,
    start_high: tuple | None,
    progress: bool,
    hold_steps: int,
    control_scales: tuple | None,
) -> Dataset:
    """Run ``trajectories`` random-control rollouts and return the (x, u, xdot) tuples. Controls are
    uniform in the action box, or with ``control_scales`` in the box shrunk about its centre to
    control_scales[i % len] of its half-width for trajectory i: slow rollouts as well as fast ones
    (full-range random torques drive a damped chain much faster than a controller that settles it)."""
    env = make_env()
    rng = np.random.default_rng(seed)
    scales = tuple(control_scales or (1.0,))
    xs, us, xdots, trajs, lengths = [], [], [], [], []
    bar = progress_bar(range(trajectories), desc="collect", unit="traj", enabled=progress)
    try:
        for i in bar:
            options = None
            if start_low is not None:
                options = {"state": rng.uniform(start_low, start_high)}
            obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)), options=options)
            x = plant_state(env, obs)
            low, high = control_box(env, scales[i % len(scales)])
            steps = 0
            for k in range(max_steps):
                if k % hold_steps == 0:
                    u = rng.uniform(low, high)
                obs, _, terminated, truncated, _ = env.step(u.astype(env.action_space.dtype))
                x_next = plant_state(env, obs)
                xs.append(x)
                us.append(u)
                xdots.append((x_next - x) / dt)
                trajs.append(i)
                steps += 1
                x = x_next
                if terminated or truncated:
                    break
            lengths.append(steps)
            bar.set_postfix(samples=len(xs))
    finally:
        bar.close()
        env.close()
    meta = {
        "trajectories": trajectories,
        "max_steps": max_steps,
        "seed": seed,
        "dt": dt,
        "hold_steps": hold_steps,
        "samples": len(xs),
        "mean_length": float(np.mean(lengths)),
        **({"control_scales": list(scales)} if control_scales else {}),
    }
    return Dataset(np.array(xs), np.array(us), np.array(xdots), np.array(trajs), meta)


def probe(
    make_env: Callable[[], gym.Env],
    dt: float,
    samples: int,
    state_low: tuple,
    state_high: tuple,
    seed: int,
    first_traj: int,
    progress: bool,
    control_scale: float,
) -> Dataset:
    """``samples`` one-step transitions: the plant set to a state drawn uniformly in
    [state_low, state_high], one control uniform in the action box (shrunk about its centre to
    ``control_scale`` of its half-width: 0 is the centre alone), one step. Each is a
    trajectory of its own (numbered from ``first_traj``), so the train/validation split and the
    multi-step loss treat it as a rollout of one step. Random rollouts cover the states that
    random controls drive the plant through; probes cover a box chosen by the user, e.g. a
    mechanism at rest at any angle, where a rollout of random controls never stays."""
    env = make_env()
    rng = np.random.default_rng(seed)
    low, high = control_box(env, control_scale)
    xs, us, xdots = [], [], []
    bar = progress_bar(range(samples), desc="probe", unit="state", enabled=progress)
    try:
        for _ in bar:
            obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)), options={"state": rng.uniform(state_low, state_high)})
            x = plant_state(env, obs)
            u = rng.uniform(low, high)
            obs, *_ = env.step(u.astype(env.action_space.dtype))
            xs.append(x)
            us.append(u)
            xdots.append((plant_state(env, obs) - x) / dt)
    finally:
        bar.close()
        env.close()
    meta = {"probes": samples, "seed": seed, "dt": dt, "samples": samples, "control_scale": control_scale}
    return Dataset(np.array(xs), np.array(us), np.array(xdots), first_traj + np.arange(samples), meta)
