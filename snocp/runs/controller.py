"""A trained model's controller as a user's loop calls it: obs -> action, for one problem and mode
(:class:`Controller`; :func:`snocp.runs.pipeline.load_controller` builds what it needs first)."""

from __future__ import annotations

import numpy as np

from snocp.control.factory import make_mpc
from snocp.control.mpc import MPCController
from snocp.problem import Problem, modes
from snocp.runs.cache import Artifacts


def goal_state(problem: Problem, goal=None) -> np.ndarray:
    """The full goal state: ``task.goal_state`` with ``goal`` written into ``task.goal_indices``."""
    x_goal = np.array(problem.task.goal_state, dtype=float)
    if goal is not None:
        goal = np.asarray(goal, dtype=float).reshape(-1)
        idx = list(problem.task.goal_indices)
        if len(goal) != len(idx):
            raise ValueError(f"goal: expected {len(idx)} values (state entries {idx}), got {len(goal)}")
        if not np.all(np.isfinite(goal)):
            raise ValueError("goal: expected finite numbers")
        x_goal[idx] = goal
    return x_goal


class Controller:
    """obs -> action for one problem and mode. Call ``reset(goal)`` at each episode start."""

    def __init__(self, problem: Problem, mpc: MPCController, mode: str, artifacts: Artifacts | None = None):
        self.problem, self.mpc, self.mode, self.artifacts = problem, mpc, mode, artifacts
        self.episode_steps = problem.evaluation.steps
        self.goal = goal_state(problem)
        self.mpc.reset(self.goal)

    def reset(self, goal=None) -> None:
        self.goal = goal_state(self.problem, goal)
        self.mpc.reset(self.goal)

    def __call__(self, obs) -> np.ndarray:
        return self.mpc(np.asarray(obs, dtype=float)).astype(np.float32)

    @property
    def records(self):
        """The steps since the last ``reset``, one :class:`snocp.control.mpc.StepRecord` each."""
        return self.mpc.records


def controller_for(problem: Problem, artifacts: Artifacts, mode: str) -> Controller:
    """The Controller of ``mode`` on built ``artifacts``. Only a mode that needs the torch model
    (mppi) gets the checkpoint; the others read the export alone, so they run without torch."""
    checkpoint = artifacts.checkpoint if modes.get(mode).needs_checkpoint else None
    return Controller(problem, make_mpc(problem, artifacts.export_dir, mode, checkpoint), mode, artifacts)
