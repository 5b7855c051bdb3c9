"""Receding-horizon control over a multiple-shooting OCP.

Every step: solve from the shifted previous plan (primal and dual warm start), apply the first
control, keep the plan. ``MPCController`` is that loop; a subclass says how one step's plan is
computed (``_plan``). Two ways to solve, by mode:

- ``NLPController`` (autodiff, fd, structured_nlp, oracle; here): IPOPT (or fatrop) on the
  nonlinear NLP, whatever derivatives the dynamics function carries. With the structured function
  IPOPT sees A and B as the constraint Jacobian, which is not the exact one; that is the paper's
  method taken literally, kept measurable as ``structured_nlp``.
- ``SQPController`` (structured, autodiff_sqp, fd_sqp; :mod:`snocp.control.sqp`): an SQP on the
  learned A, B or on the exact tangent, each QP on the dynamics linearised along the current plan.

With ``ocp.plan`` (``planner``, snocp.control.plan) the first step of an episode (and every
``replan_every`` steps) first solves the planner's OCP over the rest of the episode; its states
become the episode's ``reference``, and node k of step t's OCP tracks column t + k of it
(``target``) instead of the goal. With ``ocp.approach_time`` (``spec.approach_steps``) the
reference is the minimum-jerk path from the first step's state to the goal
(:mod:`snocp.control.approach`).

With an ``estimator`` (offset-free MPC, :mod:`snocp.control.estimator`) every solved step first
updates the disturbance estimate from the last transition and, with ``target_control``, the
steady-state control ``u_target`` that the cost then tracks. Any mode can carry one; today only
the SQP modes do (their plans add the estimate to the learned xdot).

A solve that fails (IPOPT error, non-finite numbers) never stops the loop: the controller applies
the shifted previous plan's first control and records the fallback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import casadi as ca
import numpy as np

from snocp.control.approach import approach_reference
from snocp.control.estimator import OffsetFree
from snocp.control.ocp import MultipleShootingOCP, OCPSpec, Plan, SolveResult
from snocp.control.plan import EpisodePlanner

USABLE_STATUSES = (
    "Solve_Succeeded",
    "Solved_To_Acceptable_Level",
    "Maximum_Iterations_Exceeded",
    "Maximum_CpuTime_Exceeded",
    "Maximum_WallTime_Exceeded",
)
CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")  # IPOPT's: at its tolerance


@dataclass
class StepRecord:
    """One MPC step as ``steps.csv`` holds it: the measured state, the applied control, the
    controller's whole call and the solver's share of it (seconds), iterations, the last solve's
    status, and whether the step applied the shifted previous plan because its solve failed.
    ``plan``: at a step where ``ocp.plan`` planned the episode, whether that plan converged
    ("converged"; "not_converged": its iteration budget spent first; "failed": no usable plan)."""

    x: np.ndarray
    u: np.ndarray
    step_time: float  # whole controller call, seconds
    solver_time: float  # IPOPT's own time summed over the solves of this step, seconds
    iterations: int  # IPOPT iterations summed over the solves of this step
    status: str
    fallback: bool
    solves: int = 1
    converged: bool = False  # the step's solve reached its own tolerance (not its iteration budget)
    plan: str | None = None


class StepOutcome(NamedTuple):
    """What ``_plan`` returns for one step: the plan (the guess if nothing better), the last
    solve's status, the solver time and iterations summed over its solves, and whether the plan
    may be applied (False: the step falls back to the shifted previous plan); whether the solve
    reached its tolerance rather than its iteration budget."""

    plan: Plan
    status: str
    solver_time: float
    iterations: int
    solves: int
    ok: bool
    converged: bool = False


class ClosedLoopController(Protocol):
    """What an episode runs: ``reset(goal)`` at its start, ``__call__(x) -> u`` at every step, one
    :class:`StepRecord` per step in ``records``, and the count of failed solves in a row.
    :class:`MPCController` is one, and so is the sampling :class:`snocp.control.mppi.MPPIController`."""

    spec: OCPSpec

    def reset(self, goal: np.ndarray) -> None: ...

    def __call__(self, x: np.ndarray) -> np.ndarray: ...

    @property
    def records(self) -> list[StepRecord]: ...

    @property
    def consecutive_failures(self) -> int: ...


def usable(res: SolveResult) -> bool:
    """Whether a solve's plan may be applied: a usable status and finite numbers."""
    return res.status in USABLE_STATUSES and bool(np.all(np.isfinite(res.plan.X)) and np.all(np.isfinite(res.plan.U)))


@dataclass
class _Memory:
    plan: Plan | None = None
    failures: int = 0
    records: list[StepRecord] = field(default_factory=list)


class MPCController:
    """Shared receding-horizon logic; subclasses say how one step's plan is computed."""

    ocp: MultipleShootingOCP  # the OCP whose plans are shifted and held (set by each subclass)

    def __init__(self, spec: OCPSpec):
        self.spec = spec
        self.goal = np.zeros(spec.nx)
        self.reference: np.ndarray | None = None  # (nx, T): the goal of each step of the episode
        self.control_reference: np.ndarray | None = None  # (nu, T'): the control of each step (plan.track_controls)
        self.u_target: np.ndarray | None = None  # (nu,): this step's steady-state control (target_control)
        self.planner: EpisodePlanner | None = None  # ocp.plan: plans of the rest of the episode (snocp.control.plan)
        self.estimator: OffsetFree | None = None  # offset-free MPC: the disturbance estimate (snocp.control.estimator)
        self.episode_plan: Plan | None = None  # the planned states and controls, in episode time
        self._first_guess: Plan | None = None
        self.memory = _Memory()
        self.fault_steps: set[int] = set()  # steps at which to force a failed solve (fault injection)

    def reset(self, goal: np.ndarray, reference: np.ndarray | None = None, guess: Plan | None = None) -> None:
        """A new episode towards ``goal``; with ``reference`` (nx, T), node k of step t's OCP
        tracks column t + k of it (``goal`` beyond its end); ``guess``: the first step's initial
        plan (else the start state held)."""
        self.goal = np.asarray(goal, dtype=float).reshape(self.spec.nx)
        self.reference = self.control_reference = self.u_target = None
        if reference is not None:
            ref = np.asarray(reference, dtype=float)
            if ref.ndim != 2 or ref.shape[0] != self.spec.nx:
                raise ValueError(f"reference: expected shape ({self.spec.nx}, T), got {ref.shape}")
            self.reference = np.hstack([ref, self.goal.reshape(-1, 1)])
        self.episode_plan = None
        self._first_guess = guess if guess is not None and guess.U.shape[1] == self.spec.horizon else None
        self.memory = _Memory()
        if self.estimator is not None:
            self.estimator.reset()

    def target(self) -> np.ndarray:
        """The goal of each node of this step's OCP, (nx, N+1), or the one goal (nx,). With a
        control reference (``ocp.plan.track_controls``) its nu rows follow, (nx + nu, N+1): the
        plan's control at each node, beyond the plan's end the steady-state control ``u_target``
        (``structured.target_control``) or zero. Without a plan, ``u_target`` is every node's."""
        t, N = len(self.memory.records), self.spec.horizon
        nodes = np.arange(t, t + N + 1)
        if self.reference is None:
            if self.u_target is None:
                return self.goal
            goals = np.tile(self.goal.reshape(-1, 1), (1, N + 1))
        else:
            goals = self.reference[:, np.minimum(nodes, self.reference.shape[1] - 1)]
        if self.control_reference is None and self.u_target is None:
            return goals
        U_ref = np.zeros((self.spec.nu, N + 1))
        if self.u_target is not None:
            U_ref[:] = self.u_target.reshape(-1, 1)
        if self.control_reference is not None:
            inside = nodes < self.control_reference.shape[1]
            U_ref[:, inside] = self.control_reference[:, nodes[inside]]
        return np.vstack([goals, U_ref])

    @property
    def records(self) -> list[StepRecord]:
        return self.memory.records

    @property
    def consecutive_failures(self) -> int:
        return self.memory.failures

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float).reshape(self.spec.nx)
        mem = self.memory
        step = len(mem.records)
        plan_time: float = 0.0
        plan_iterations = 0
        plan_status: str | None = None
        if self.planner is not None and self.planner.due(step):
            plan_time, plan_iterations, plan_status = self._run_episode_planner(self.planner, x, step)
        elif step == 0 and self.spec.approach_steps and self.reference is None:
            path = approach_reference(x, self.goal, self.spec.approach_steps)
            self.reference = np.hstack([path, self.goal.reshape(-1, 1)])
        if mem.plan is not None:
            guess = self.ocp.shift(mem.plan)
        else:
            guess = self._first_guess if self._first_guess is not None else self.ocp.initial_plan(x)
            guess = Plan(guess.X.copy(), guess.U.copy())
        guess.X[:, 0] = x
        if step in self.fault_steps:
            outcome = StepOutcome(guess, "Injected_Fault", 0.0, 0, 0, False)
        else:
            self._estimate(x)
            outcome = self._solve_step(x, guess)
        if outcome.ok:
            mem.plan, mem.failures, fallback = outcome.plan, 0, False
        else:
            mem.plan, mem.failures, fallback = guess, mem.failures + 1, True
        u = np.clip(mem.plan.U[:, 0], self.spec.u_lower, self.spec.u_upper)
        if not np.all(np.isfinite(u)):
            u = np.clip(np.zeros(self.spec.nu), self.spec.u_lower, self.spec.u_upper)
            mem.plan = self.ocp.initial_plan(x)
        mem.records.append(
            StepRecord(
                x=x.copy(),
                u=u.copy(),
                step_time=time.perf_counter() - t0,
                solver_time=outcome.solver_time + plan_time,
                iterations=outcome.iterations + plan_iterations,
                status=outcome.status,
                fallback=fallback,
                solves=outcome.solves,
                converged=outcome.converged,
                plan=plan_status,
            )
        )
        return u

    def _estimate(self, x: np.ndarray) -> None:
        """Offset-free MPC, before a step's solve: the disturbance estimate from the last
        transition (ending in the measured ``x``) and, with ``target_control``, this step's
        steady-state control."""
        if self.estimator is None:
            return
        self.estimator.update(x, self.memory.records[-1] if self.memory.records else None)
        if self.estimator.options.target_control:
            self.u_target = self.estimator.steady_control(self.goal)

    def _run_episode_planner(self, planner: EpisodePlanner, x: np.ndarray, t: int) -> tuple[float, int, str]:
        """``ocp.plan`` at step t: the plan from x to the episode's end replaces the reference
        from t on, and its first nodes are this step's guess (the tracker starts afresh on it).
        A failed plan keeps the last one (at step 0: the plain goal). Returns the planner's
        solver time and iterations (counted in this step's record) and the plan's outcome
        (``StepRecord.plan``)."""
        P, solver_time, iterations, converged = planner.solve(x, self.goal, t, self.episode_plan)
        if P is None:
            return solver_time, iterations, "failed"
        status = "converged" if converged else "not_converged"
        T, N = planner.steps, self.spec.horizon
        if self.episode_plan is None:
            self.episode_plan = Plan(np.tile(x.reshape(-1, 1), (1, T + 1)), np.zeros((self.spec.nu, T)))
        self.episode_plan.X[:, t:] = P.X
        self.episode_plan.U[:, t:] = P.U
        self.reference = np.hstack([self.episode_plan.X, self.goal.reshape(-1, 1)])
        if planner.track_controls:
            self.control_reference = self.episode_plan.U
        if P.U.shape[1] >= N:
            self._first_guess = Plan(P.X[:, : N + 1].copy(), P.U[:, :N].copy())
            self.memory.plan = None  # the step starts on the new plan, not on the shifted old one
        return solver_time, iterations, status

    def applied(self, u: np.ndarray) -> None:
        """Record that the plant received ``u`` at the last step instead of the returned control
        (exploration noise, an actuator's own limits): the offset-free estimate then attributes
        the next transition to the control that caused it, not to a disturbance."""
        if self.memory.records:
            self.memory.records[-1].u = np.asarray(u, dtype=float).reshape(self.spec.nu).copy()

    def _solve_step(self, x: np.ndarray, guess: Plan) -> StepOutcome:
        raise NotImplementedError


class NLPController(MPCController):
    """IPOPT on the nonlinear multiple-shooting NLP with dynamics ``f``."""

    def __init__(self, spec: OCPSpec, f: ca.Function):
        super().__init__(spec)
        self.ocp = MultipleShootingOCP(spec, f)

    def _solve_step(self, x: np.ndarray, guess: Plan) -> StepOutcome:
        res = self.ocp.solve(x, self.target(), guess)
        converged = res.status in CONVERGED_STATUSES
        return StepOutcome(res.plan, res.status, res.solver_time, res.iterations, 1, usable(res), converged)
