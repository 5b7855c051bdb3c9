"""``load_controller``: a problem file in, a ready receding-horizon controller out."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from snocp import export
from snocp.config import Problem, load_problem
from snocp.mpc import LTVController, MPCController, NLPController
from snocp.ocp import OCPSpec
from snocp.pipeline import Artifacts, build


def ocp_spec(problem: Problem) -> OCPSpec:
    o = problem.ocp
    return OCPSpec(nx=problem.nx, nu=problem.nu, horizon=o.horizon, dt=problem.env.dt, Q=o.Q, R=o.R,
                   Q_terminal=o.Q_terminal, x_lower=o.x_lower, x_upper=o.x_upper, u_lower=o.u_lower,
                   u_upper=o.u_upper, ipopt=dict(o.ipopt),
                   proximal_weight=problem.structured.proximal_weight,
                   soft_bound_weight=o.soft_bound_weight)


def make_mpc(problem: Problem, export_dir: Path, mode: str) -> MPCController:
    """The MPC of ``mode`` on the exported dynamics in ``export_dir``."""
    spec = ocp_spec(problem)
    if mode == "structured" and problem.structured.method == "ltv":
        AB = export.load_function(export_dir / export.MODE_FILES["AB"])
        return LTVController(spec, AB, problem.structured.sqp_iterations, problem.structured.step_tolerance,
                             problem.model.state_offset)
    fname = export.MODE_FILES["structured" if mode == "structured_nlp" else mode]
    return NLPController(spec, export.load_function(export_dir / fname))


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
        return self.mpc.records


def load_controller(problem_path: str | Path, mode: str = "structured", results_dir: str | Path = "results",
                    force: bool = False, progress: bool = True) -> Controller:
    """Load a problem file, build missing artifacts as ``snocp solve`` does, return a Controller."""
    from snocp.config import MODES

    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    problem = load_problem(problem_path)
    artifacts = build(problem, results_dir, force=force, progress=progress)
    return Controller(problem, make_mpc(problem, artifacts.export_dir, mode), mode, artifacts)
