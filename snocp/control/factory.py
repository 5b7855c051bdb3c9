"""The controller factory: a problem and a trained model's export in, the controller of a mode
out (:func:`make_mpc`). Each mode of :mod:`snocp.problem.modes` has one builder here
(:data:`BUILDERS`); the OCP they share is :func:`ocp_spec`, its cost :func:`problem_cost`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from snocp.control.linearization import HorizonPass
from snocp.control.mpc import ClosedLoopController, MPCController, NLPController
from snocp.control.netpass import NetPass
from snocp.control.ocp import OCPSpec
from snocp.control.plan import EpisodePlanner, Planner
from snocp.control.sqp import SQPController, SQPOptions
from snocp.control.true_pass import TruePass
from snocp.model import export
from snocp.problem import LQR_TERMINAL, PlanConfig, Problem, modes
from snocp.problem.cost import Cost, from_config, lqr_terminal_weight
from snocp.problem.modes import MODE_NAMES

_COSTS: dict = {}
_TERMINAL_WEIGHTS: dict = {}  # (export_dir, ocp and task sections, dt) -> P of ocp.Q_terminal: lqr


def problem_cost(problem: Problem, export_dir: str | Path | None = None) -> Cost:
    """The problem's cost object (built once per process and problem; with ``ocp.Q_terminal: lqr``
    once per trained model, whose export in ``export_dir`` gives the terminal weight)."""
    lqr = problem.ocp.Q_terminal == LQR_TERMINAL
    lqr_export = _lqr_export(problem, export_dir) if lqr else None
    # Functions given in Python are told apart by identity (two lambdas share a qualified name).
    key = (
        problem.path,
        problem.section_hash("ocp", "task"),
        id(problem.ocp.stage_cost),
        id(problem.ocp.terminal_cost),
        str(lqr_export) if lqr_export is not None else None,
    )
    if key not in _COSTS:
        P = terminal_weight(problem, lqr_export) if lqr_export is not None else None
        _COSTS[key] = from_config(problem.ocp, problem.task, problem.nx, problem.nu, problem.base_dir, P)
    return _COSTS[key]


def _lqr_export(problem: Problem, export_dir: str | Path | None) -> str | Path:
    """The export whose model gives ``ocp.Q_terminal: lqr`` its matrix (an error without one)."""
    if export_dir is None:
        raise ValueError(
            f"{problem.path}: ocp.Q_terminal: {LQR_TERMINAL} is computed from the trained model: pass its export_dir"
        )
    return export_dir


def terminal_weight(problem: Problem, export_dir: str | Path) -> np.ndarray:
    """The matrix of ``ocp.Q_terminal: lqr``: :func:`lqr_weight_at_goal` of the learned model in
    ``export_dir`` with its exact Jacobian. The same P for every mode of one model, so their
    costs stay equal."""
    key = (str(export_dir), problem.section_hash("ocp", "task"), problem.env.dt)
    if key not in _TERMINAL_WEIGHTS:
        f = export.tangent_function(export.load_function(Path(export_dir) / export.FUNCTION_FILES["autodiff"]))
        _TERMINAL_WEIGHTS[key] = lqr_weight_at_goal(problem, f)
    return _TERMINAL_WEIGHTS[key]


def lqr_weight_at_goal(problem: Problem, tangent: ca.Function) -> np.ndarray:
    """P of the infinite-horizon LQR with the stage weights Q, R on the dynamics ``tangent`` ((x, u)
    -> (f, df/dx, df/du)) linearised at ``task.goal_state`` and u = 0 (clipped to the bounds), in
    the OCP's Euler step x+ = x + dt f."""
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
    Q_terminal: tuple | np.ndarray
    if isinstance(o.Q_terminal, str):  # LQR_TERMINAL, the one word the reader allows
        Q_terminal = terminal_weight(problem, _lqr_export(problem, export_dir))
    else:
        Q_terminal = o.Q_terminal
    if problem.env.dt is None:
        raise ValueError(f"{problem.path}: env.dt: no time step (not resolved from a plant, nor set)")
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
        approach_steps=0 if o.approach_time is None else max(1, round(o.approach_time / problem.env.dt)),
    )


def has_oracle(problem: Problem) -> bool:
    """Whether the problem's plant carries true dynamics (``Plant.vector_field``)."""
    return problem.plant is not None and problem.plant.plant.has_dynamics


def true_dynamics(problem: Problem, dt: float | None = None) -> ca.Function:
    """The plant's true (x, u) -> xdot as a CasADi Function (see ``Plant.dynamics``)."""
    if not has_oracle(problem):
        raise ValueError(
            f"{problem.path}: no true dynamics for {problem.env.id} (register a Plant with a vector_field)"
        )
    return problem.plant.plant.dynamics(problem.nx, problem.nu, dt, problem.env.kwargs)


# --------------------------------------------------------------------------------- builders
# (problem, the trained model's export folder, its checkpoint if the mode needs it) -> the controller
Builder = Callable[[Problem, Path, dict | None], ClosedLoopController]


def _sqp_spec(problem: Problem, export_dir: Path) -> OCPSpec:
    """The OCP of the SQP modes: the problem's, with ``structured.ipopt`` (the IPOPT QP's options) if set."""
    spec = ocp_spec(problem, export_dir)
    if problem.structured.ipopt is not None:
        spec = replace(spec, ipopt=dict(problem.structured.ipopt))
    return spec


def _sqp(derivatives: str) -> Callable[[Problem, Path, dict | None], SQPController]:
    """The SQP with the structured section's settings on one derivative source: the learned A, B
    ("AB"), or the exact tangent of the network by autodiff or finite differences."""

    def build(problem: Problem, export_dir: Path, checkpoint: dict | None) -> SQPController:
        spec = _sqp_spec(problem, export_dir)
        lin = export.load_function(Path(export_dir) / export.FUNCTION_FILES[derivatives])
        if derivatives != "AB":
            lin = export.tangent_function(lin)
        st = problem.structured
        exact = None
        if derivatives == "AB" and st.exact_fallback:
            # The globalisation of the structured SQP: the exact tangent where A, B stall
            # (docs/studies/structured-sqp.md).
            exact = export.tangent_function(export.load_function(Path(export_dir) / export.FUNCTION_FILES["autodiff"]))
        # The horizon-wide passes batched (one pass of each subnet for all nodes), where the
        # weights are at hand; finite differences stay on the mapped function they difference.
        # Both SQP modes' passes run in numpy (snocp.control.netpass: several times faster than
        # CasADi's generic BLAS on a wide net), so that structured and autodiff_sqp differ only in
        # the derivative: A, B by one forward pass, the exact tangent by a reverse pass.
        horizon_pass: HorizonPass = None
        exact_pass: HorizonPass = None
        net = export.weights_of(export_dir, checkpoint)
        if net is not None:
            if derivatives == "AB":
                numpy_pass = NetPass(net)
                horizon_pass = numpy_pass.ab
                exact_pass = numpy_pass.tangent if exact is not None else None
            elif derivatives == "autodiff":
                horizon_pass = NetPass(net).tangent
        options = SQPOptions.from_config(st, problem.model)
        return SQPController(spec, lin, options, exact=exact, AB_horizon=horizon_pass, exact_horizon=exact_pass)

    return build


def _nlp(function: str) -> Callable[[Problem, Path, dict | None], NLPController]:
    """IPOPT on the full nonlinear NLP, with the derivatives the exported ``function`` carries."""

    def build(problem: Problem, export_dir: Path, checkpoint: dict | None) -> NLPController:
        spec = ocp_spec(problem, export_dir)
        if function == "fd":
            # Finite differences give first derivatives; a Hessian by differencing them again is
            # neither accurate nor affordable, so fd pairs with IPOPT's quasi-Newton Hessian.
            # (IPOPT's quasi-Newton Hessian has no fatrop counterpart: fd stays on IPOPT.)
            spec = replace(spec, ipopt={**spec.ipopt, **problem.ocp.fd_ipopt}, solver="ipopt")
        return NLPController(spec, export.load_function(Path(export_dir) / export.FUNCTION_FILES[function]))

    return build


def _structured(problem: Problem, export_dir: Path, checkpoint: dict | None) -> MPCController:
    method = problem.structured.method
    return (_sqp("AB") if method == "ltv" else _nlp("structured"))(problem, export_dir, checkpoint)


def _oracle(problem: Problem, export_dir: Path, checkpoint: dict | None) -> NLPController:
    # The plant's one-step map over dt as xdot, so the OCP's Euler step reproduces the plant.
    return NLPController(ocp_spec(problem, export_dir), true_dynamics(problem, problem.env.dt))


def _oracle_sqp(problem: Problem, export_dir: Path, checkpoint: dict | None) -> SQPController:
    # The structured section's SQP (its iterations, QP solver, offset-free estimate) on the true
    # one-step map: set beside structured, what the controller loses to the learned model.
    spec = _sqp_spec(problem, export_dir)
    st = problem.structured
    dt = spec.dt  # the env's, resolved
    one_step = true_dynamics(problem, dt)
    horizon_pass = TruePass(one_step, true_dynamics(problem), dt)
    options = SQPOptions.from_config(st, problem.model)  # no exact fallback: the tangent is the truth's
    return SQPController(spec, export.tangent_function(one_step), options, AB_horizon=horizon_pass)


def _mppi(problem: Problem, export_dir: Path, checkpoint: dict | None) -> ClosedLoopController:
    from snocp.control.mppi import MPPIController  # deferred: torch
    from snocp.model.train import build_model  # deferred: torch

    if checkpoint is None:
        raise ValueError("mode mppi needs the trained checkpoint")
    mp = problem.mppi
    sigma = mp.noise_sigma or tuple(0.25 * (h - l) for l, h in zip(problem.ocp.u_lower, problem.ocp.u_upper))
    return MPPIController(
        ocp_spec(problem, export_dir),
        build_model(checkpoint),
        mp.num_samples,
        mp.lambda_,
        sigma,
        mp.horizon or problem.ocp.horizon,
        mp.seed,
        bound_penalty=mp.bound_penalty,
        terminal_weight=mp.terminal_weight,
        variant=mp.variant,
        sample_null_action=mp.sample_null_action,
        noise_abs_cost=mp.noise_abs_cost,
        iterations=mp.iterations,
        w_action_seq_cost=mp.w_action_seq_cost,
        delta_t=mp.delta_t,
        num_support_pts=mp.num_support_pts,
        kernel_sigma=mp.kernel_sigma,
    )


BUILDERS: dict[str, Builder] = {
    "structured": _structured,
    "autodiff_sqp": _sqp("autodiff"),
    "fd_sqp": _sqp("fd"),
    "autodiff": _nlp("autodiff"),
    "fd": _nlp("fd"),
    "structured_nlp": _nlp("structured"),
    "oracle": _oracle,
    "oracle_sqp": _oracle_sqp,
    "mppi": _mppi,
}
assert set(BUILDERS) == set(MODE_NAMES), "every mode of snocp.problem.modes has one builder"


def make_mpc(problem: Problem, export_dir: Path, mode: str, checkpoint: dict | None = None) -> ClosedLoopController:
    """The controller of ``mode`` (``snocp.problem.modes``): MPC on the exported dynamics in ``export_dir``
    (``oracle``: on the plant's true equations; ``mppi``: sampling on the torch model of ``checkpoint``)."""
    modes.get(mode)  # an unknown mode: a ValueError naming the closest
    build = BUILDERS[mode]
    mpc = build(problem, export_dir, checkpoint)
    plan = problem.ocp.plan
    if plan is not None and isinstance(mpc, MPCController):
        mpc.planner = episode_planner(problem, lambda p: _receding(build(p, export_dir, checkpoint), mode))
    return mpc


def _receding(controller: ClosedLoopController, mode: str) -> MPCController:
    """A controller that ``ocp.plan`` can plan with: an MPC one (it holds its plan)."""
    if not isinstance(controller, MPCController):
        raise TypeError(f"ocp.plan: mode {mode} plans with {type(controller).__name__}, not an MPC controller")
    return controller


def episode_planner(problem: Problem, build: Callable[[Problem], Planner]) -> EpisodePlanner:
    """The planner of ``ocp.plan``: ``build(plan problem) -> controller`` for each plan length."""
    plan = _plan_config(problem)
    return EpisodePlanner(
        lambda n: build(plan_problem(problem, n)),
        plan_steps(problem),
        plan.replan_every,
        problem.ocp.horizon,
        plan.track_controls,
    )


def _plan_config(problem: Problem) -> PlanConfig:
    if problem.ocp.plan is None:
        raise ValueError(f"{problem.path}: ocp.plan: not set (no episode plan)")
    return problem.ocp.plan


def plan_steps(problem: Problem) -> int:
    """The episode length that ``ocp.plan`` plans for: ``plan.steps``, else ``evaluation.steps``."""
    return _plan_config(problem).steps or problem.evaluation.steps


def plan_problem(problem: Problem, steps: int | None = None) -> Problem:
    """The problem whose OCP is ``ocp.plan``'s: ``steps`` nodes (default: the whole episode,
    :func:`plan_steps`) with the plan's weights, solved to convergence (``plan.iterations`` SQP
    iterations on the first step, which is the only one it solves), without an offset-free estimate,
    its control bounds shrunk about their midpoint to ``plan.control_scale`` of their half-width."""
    o, plan, st = problem.ocp, _plan_config(problem), problem.structured
    lo, hi = np.asarray(o.u_lower, float), np.asarray(o.u_upper, float)
    mid, half = (hi + lo) / 2, plan.control_scale * (hi - lo) / 2
    ocp = replace(
        o,
        horizon=steps or plan_steps(problem),
        plan=None,
        Q=plan.Q or o.Q,
        R=plan.R or o.R,
        Q_terminal=plan.Q_terminal or o.Q_terminal,
        u_lower=o.u_lower if plan.control_scale == 1.0 else tuple(mid - half),
        u_upper=o.u_upper if plan.control_scale == 1.0 else tuple(mid + half),
    )
    structured = replace(
        st,
        sqp_iterations=plan.iterations,
        first_iterations=plan.iterations,
        disturbance_gain=0.0,
        disturbance_indices=None,
    )
    return replace(problem, ocp=ocp, structured=structured)
