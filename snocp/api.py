"""``load_controller``: a problem file in, a ready receding-horizon controller out."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from snocp.config import Problem, load_problem
from snocp.cost import Cost, from_config
from snocp.mpc import MPCController
from snocp.ocp import OCPSpec
from snocp.pipeline import Artifacts, build


_COSTS: dict = {}


def problem_cost(problem: Problem) -> Cost:
    """The problem's cost object (built once per process and problem)."""
    # Functions given in Python are told apart by identity (two lambdas share a qualified name).
    key = (problem.path, problem.section_hash("ocp", "task"), id(problem.ocp.stage_cost), id(problem.ocp.terminal_cost))
    if key not in _COSTS:
        _COSTS[key] = from_config(problem.ocp, problem.task, problem.nx, problem.nu, problem.base_dir)
    return _COSTS[key]


def ocp_spec(problem: Problem) -> OCPSpec:
    o = problem.ocp
    return OCPSpec(nx=problem.nx, nu=problem.nu, horizon=o.horizon, dt=problem.env.dt, Q=o.Q, R=o.R,
                   Q_terminal=o.Q_terminal, x_lower=o.x_lower, x_upper=o.x_upper, u_lower=o.u_lower,
                   u_upper=o.u_upper, ipopt=dict(o.ipopt),
                   proximal_weight=problem.structured.proximal_weight,
                   soft_bound_weight=o.soft_bound_weight, cost=problem_cost(problem),
                   solver=o.solver, fatrop=dict(o.fatrop))


def has_oracle(problem: Problem) -> bool:
    """Whether the problem's plant carries true dynamics (``Plant.vector_field``)."""
    return problem.plant is not None and problem.plant.plant.has_dynamics


def true_dynamics(problem: Problem, dt: float | None = None):
    """The plant's true (x, u) -> xdot as a CasADi Function (see ``Plant.dynamics``)."""
    if not has_oracle(problem):
        raise ValueError(f"{problem.path}: no true dynamics for {problem.env.id} (register a Plant with a vector_field)")
    return problem.plant.plant.dynamics(problem.nx, problem.nu, dt, problem.env.kwargs)


def make_mpc(problem: Problem, export_dir: Path, mode: str, checkpoint: dict | None = None) -> MPCController:
    """The controller of ``mode`` (``snocp.modes``): MPC on the exported dynamics in ``export_dir``
    (``oracle``: on the plant's true equations; ``mppi``: sampling on the torch model of ``checkpoint``)."""
    from snocp import modes

    return modes.get(mode).build(problem, export_dir, checkpoint)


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


def load_controller(problem: str | Path | Problem, mode: str = "structured", results_dir: str | Path = "results",
                    force: bool = False, progress: bool = True) -> Controller:
    """Load a problem (file or object), build missing artifacts as ``snocp solve`` does (for a
    problem with ``data.source``, from the log alone: no plant needed), return a Controller."""
    from snocp import modes

    modes.get(mode)                                   # an unknown mode fails before any work
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    artifacts = build(problem, results_dir, force=force, progress=progress)
    return controller_for(problem, artifacts, mode)


def controller_for(problem: Problem, artifacts: Artifacts, mode: str) -> Controller:
    """The Controller of ``mode`` on built ``artifacts``. Only a mode that needs the torch model
    (mppi) gets the checkpoint; the others read the export alone, so they run without torch."""
    from snocp import modes

    checkpoint = artifacts.checkpoint if modes.get(mode).needs_checkpoint else None
    return Controller(problem, make_mpc(problem, artifacts.export_dir, mode, checkpoint), mode, artifacts)
