"""``load_controller``: a problem file in, a ready receding-horizon controller out."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from snocp.control.mpc import MPCController
from snocp.control.ocp import OCPSpec
from snocp.control.plan import EpisodePlanner
from snocp.problem import LQR_TERMINAL, Problem, load_problem
from snocp.problem.cost import Cost, from_config
from snocp.runs.pipeline import Artifacts, build

_COSTS: dict = {}
_TERMINAL_WEIGHTS: dict = {}  # (export_dir, ocp and task sections, dt) -> P of ocp.Q_terminal: lqr


def problem_cost(problem: Problem, export_dir: str | Path | None = None) -> Cost:
    """The problem's cost object (built once per process and problem; with ``ocp.Q_terminal: lqr``
    once per trained model, whose export in ``export_dir`` gives the terminal weight)."""
    lqr = problem.ocp.Q_terminal == LQR_TERMINAL
    if lqr and export_dir is None:
        raise ValueError(
            f"{problem.path}: ocp.Q_terminal: {LQR_TERMINAL} is computed from the trained model: pass its export_dir"
        )
    # Functions given in Python are told apart by identity (two lambdas share a qualified name).
    key = (
        problem.path,
        problem.section_hash("ocp", "task"),
        id(problem.ocp.stage_cost),
        id(problem.ocp.terminal_cost),
        str(export_dir) if lqr else None,
    )
    if key not in _COSTS:
        P = terminal_weight(problem, export_dir) if lqr else None
        _COSTS[key] = from_config(problem.ocp, problem.task, problem.nx, problem.nu, problem.base_dir, P)
    return _COSTS[key]


def terminal_weight(problem: Problem, export_dir: str | Path) -> np.ndarray:
    """The matrix of ``ocp.Q_terminal: lqr``: :func:`lqr_weight_at_goal` of the learned model in
    ``export_dir`` with its exact Jacobian. The same P for every mode of one model, so their
    costs stay equal."""
    from snocp.model import export

    key = (str(export_dir), problem.section_hash("ocp", "task"), problem.env.dt)
    if key not in _TERMINAL_WEIGHTS:
        f = export.tangent_function(export.load_function(Path(export_dir) / export.MODE_FILES["autodiff"]))
        _TERMINAL_WEIGHTS[key] = lqr_weight_at_goal(problem, f)
    return _TERMINAL_WEIGHTS[key]


def lqr_weight_at_goal(problem: Problem, tangent) -> np.ndarray:
    """P of the infinite-horizon LQR with the stage weights Q, R on the dynamics ``tangent`` ((x, u)
    -> (f, df/dx, df/du)) linearised at ``task.goal_state`` and u = 0 (clipped to the bounds), in
    the OCP's Euler step x+ = x + dt f."""
    from snocp.problem.cost import lqr_terminal_weight

    o, dt = problem.ocp, problem.env.dt
    u0 = np.clip(np.zeros(problem.nu), o.u_lower, o.u_upper)
    _, A, B = (np.array(v, dtype=float) for v in tangent(np.array(problem.task.goal_state, dtype=float), u0))
    try:
        return lqr_terminal_weight(np.eye(problem.nx) + dt * A, dt * B, o.Q, o.R)
    except ValueError as e:
        raise ValueError(f"{problem.path}: ocp.Q_terminal: {e}") from None


def ocp_spec(problem: Problem, export_dir: str | Path | None = None) -> OCPSpec:
    """The OCP of the problem's ``ocp`` section; ``export_dir`` (the trained model's export) is
    needed only by ``ocp.Q_terminal: lqr``."""
    o = problem.ocp
    cost = problem_cost(problem, export_dir)
    Q_terminal = o.Q_terminal if o.Q_terminal != LQR_TERMINAL else terminal_weight(problem, export_dir)
    return OCPSpec(
        nx=problem.nx,
        nu=problem.nu,
        horizon=o.horizon,
        dt=problem.env.dt,
        Q=o.Q,
        R=o.R,
        Q_terminal=Q_terminal,
        x_lower=o.x_lower,
        x_upper=o.x_upper,
        u_lower=o.u_lower,
        u_upper=o.u_upper,
        ipopt=dict(o.ipopt),
        proximal_weight=problem.structured.proximal_weight,
        soft_bound_weight=o.soft_bound_weight,
        cost=cost,
        solver=o.solver,
        fatrop=dict(o.fatrop),
    )


def has_oracle(problem: Problem) -> bool:
    """Whether the problem's plant carries true dynamics (``Plant.vector_field``)."""
    return problem.plant is not None and problem.plant.plant.has_dynamics


def true_dynamics(problem: Problem, dt: float | None = None):
    """The plant's true (x, u) -> xdot as a CasADi Function (see ``Plant.dynamics``)."""
    if not has_oracle(problem):
        raise ValueError(
            f"{problem.path}: no true dynamics for {problem.env.id} (register a Plant with a vector_field)"
        )
    return problem.plant.plant.dynamics(problem.nx, problem.nu, dt, problem.env.kwargs)


def make_mpc(problem: Problem, export_dir: Path, mode: str, checkpoint: dict | None = None) -> MPCController:
    """The controller of ``mode`` (``snocp.control.modes``): MPC on the exported dynamics in ``export_dir``
    (``oracle``: on the plant's true equations; ``mppi``: sampling on the torch model of ``checkpoint``)."""
    from snocp.control import modes

    build = modes.get(mode).build
    mpc = build(problem, export_dir, checkpoint)
    plan = problem.ocp.plan
    if plan is not None and isinstance(mpc, MPCController):
        mpc.planner = episode_planner(problem, lambda p: build(p, export_dir, checkpoint))
    return mpc


def episode_planner(problem: Problem, build) -> EpisodePlanner:
    """The planner of ``ocp.plan``: ``build(plan problem) -> controller`` for each plan length."""
    return EpisodePlanner(
        lambda n: build(plan_problem(problem, n)),
        plan_steps(problem),
        problem.ocp.plan.replan_every,
        problem.ocp.horizon,
        problem.ocp.plan.track_controls,
    )


def plan_steps(problem: Problem) -> int:
    """The episode length that ``ocp.plan`` plans for: ``plan.steps``, else ``evaluation.steps``."""
    return problem.ocp.plan.steps or problem.evaluation.steps


def plan_problem(problem: Problem, steps: int | None = None) -> Problem:
    """The problem whose OCP is ``ocp.plan``'s: ``steps`` nodes (default: the whole episode,
    :func:`plan_steps`) with the plan's weights, solved to convergence (``plan.iterations`` SQP
    iterations on the first step, which is the only one it solves), without an offset-free estimate."""
    o, plan, st = problem.ocp, problem.ocp.plan, problem.structured
    ocp = replace(
        o,
        horizon=steps or plan_steps(problem),
        plan=None,
        Q=plan.Q or o.Q,
        R=plan.R or o.R,
        Q_terminal=plan.Q_terminal or o.Q_terminal,
    )
    structured = replace(
        st,
        sqp_iterations=plan.iterations,
        first_iterations=plan.iterations,
        disturbance_gain=0.0,
        disturbance_indices=None,
    )
    return replace(problem, ocp=ocp, structured=structured)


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


def load_controller(
    problem: str | Path | Problem,
    mode: str = "structured",
    results_dir: str | Path = "results",
    force: bool = False,
    progress: bool = True,
) -> Controller:
    """Load a problem (file or object), build missing artifacts as ``snocp solve`` does (for a
    problem with ``data.source``, from the log alone: no plant needed), return a Controller."""
    from snocp.control import modes

    modes.get(mode)  # an unknown mode fails before any work
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    artifacts = build(problem, results_dir, force=force, progress=progress)
    return controller_for(problem, artifacts, mode)


def controller_for(problem: Problem, artifacts: Artifacts, mode: str) -> Controller:
    """The Controller of ``mode`` on built ``artifacts``. Only a mode that needs the torch model
    (mppi) gets the checkpoint; the others read the export alone, so they run without torch."""
    from snocp.control import modes

    checkpoint = artifacts.checkpoint if modes.get(mode).needs_checkpoint else None
    return Controller(problem, make_mpc(problem, artifacts.export_dir, mode, checkpoint), mode, artifacts)
