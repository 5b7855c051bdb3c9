"""Shared fixtures: a small arm problem (little data, short horizon) built once per test run."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

import snocp  # noqa: F401  (registers the envs)

ROOT = Path(__file__).resolve().parents[1]


def small_arm_config() -> dict:
    cfg = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    cfg = copy.deepcopy(cfg)
    cfg["name"] = "arm_small"
    cfg["data"].update(trajectories=80, max_steps=200)
    cfg["train"].update(epochs=40, batch_size=128)
    cfg["model"]["hidden"] = [32, 32]
    cfg["ocp"]["horizon"] = 12
    cfg["evaluation"].update(episodes=2, steps=30)
    return cfg


def euler_rollouts(field, nx: int, trajectories: int, steps: int, seed: int, dt: float):
    """A Dataset of Euler rollouts of xdot = field(x, u) under uniform random controls in [-1, 1],
    each trajectory from its own uniform start in [-1, 1]^nx (``meta['dt']`` = dt)."""
    import numpy as np

    from snocp.data.dataset import Dataset

    rng = np.random.default_rng(seed)
    xs, us, xdots, trajs = [], [], [], []
    for i in range(trajectories):
        x = rng.uniform(-1, 1, nx)
        for _ in range(steps):
            u = rng.uniform(-1, 1, 1)
            xdot = field(x, u)
            xs.append(x), us.append(u), xdots.append(xdot), trajs.append(i)
            x = x + dt * xdot
    return Dataset(np.array(xs), np.array(us), np.array(xdots), np.array(trajs), {"dt": dt})


def write_problem(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def small_arm(tmp_path_factory):
    """(problem, artifacts, results_dir) of a small trained arm model."""
    from snocp.problem import load_problem
    from snocp.runs.pipeline import build

    d = tmp_path_factory.mktemp("arm_small")
    path = write_problem(d / "arm_small.yaml", small_arm_config())
    problem = load_problem(path)
    artifacts = build(problem, d / "results", progress=False)
    return problem, artifacts, d / "results"
