"""Receding-horizon control over a multiple-shooting OCP.

Every step: solve from the shifted previous plan (primal and dual warm start), apply the first
control, keep the plan. Two ways to solve, by mode:

- ``NLPController`` (autodiff, fd, structured_nlp): IPOPT on the nonlinear NLP, whatever
  derivatives the dynamics function carries. With the structured function IPOPT sees A and B
  as the constraint Jacobian, which is not the exact one; that is the paper's method taken
  literally, kept measurable as ``structured_nlp``.
- ``LTVController`` (structured): an SQP in which every iteration freezes f, A and B along the
  current plan (one network evaluation per node gives all three), solves the convex LTV QP
  with IPOPT, and re-linearises along the new plan, up to ``sqp_iterations`` times per step.
  Its fixed points satisfy the learned nonlinear dynamics exactly; only the optimality
  condition uses A, B in place of the exact Jacobian.

A solve that fails (IPOPT error, non-finite numbers) never stops the loop: the controller applies
the shifted previous plan's first control and records the fallback.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from snocp.ocp import MultipleShootingOCP, OCPSpec, Plan, SolveResult

USABLE_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded",
                   "Maximum_CpuTime_Exceeded", "Maximum_WallTime_Exceeded")


@dataclass
class StepRecord:
    x: np.ndarray
    u: np.ndarray
    step_time: float          # whole controller call, seconds
    solver_time: float        # IPOPT's own time summed over the solves of this step, seconds
    iterations: int           # IPOPT iterations summed over the solves of this step
    status: str
    fallback: bool
    solves: int = 1


def _usable(res: SolveResult) -> bool:
    return (res.status in USABLE_STATUSES and np.all(np.isfinite(res.plan.X)) and np.all(np.isfinite(res.plan.U)))


@dataclass
class _Memory:
    plan: Plan | None = None
    failures: int = 0
    records: list = field(default_factory=list)


class MPCController:
    """Shared receding-horizon logic; subclasses say how one step's plan is computed."""

    def __init__(self, spec: OCPSpec):
        self.spec = spec
        self.goal = np.zeros(spec.nx)
        self.memory = _Memory()
        self.fault_steps: set[int] = set()    # steps at which to force a failed solve (fault injection)

    def reset(self, goal: np.ndarray) -> None:
        self.goal = np.asarray(goal, dtype=float).reshape(self.spec.nx)
        self.memory = _Memory()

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
        guess = self.ocp.shift(mem.plan) if mem.plan is not None else self.ocp.initial_plan(x)
        guess.X[:, 0] = x
        step = len(mem.records)
        if step in self.fault_steps:
            plan, status, solver_time, iters, solves, ok = None, "Injected_Fault", 0.0, 0, 0, False
        else:
            plan, status, solver_time, iters, solves, ok = self._plan(x, guess)
        if ok:
            mem.plan, mem.failures, fallback = plan, 0, False
        else:
            mem.plan, mem.failures, fallback = guess, mem.failures + 1, True
        u = np.clip(mem.plan.U[:, 0], self.spec.u_lower, self.spec.u_upper)
        if not np.all(np.isfinite(u)):
            u = np.zeros(self.spec.nu)
            mem.plan = self.ocp.initial_plan(x)
        mem.records.append(StepRecord(x=x.copy(), u=u.copy(), step_time=time.perf_counter() - t0,
                                      solver_time=solver_time, iterations=iters, status=status,
                                      fallback=fallback, solves=solves))
        return u

    def _plan(self, x: np.ndarray, guess: Plan):
        raise NotImplementedError


class NLPController(MPCController):
    """IPOPT on the nonlinear multiple-shooting NLP with dynamics ``f``."""

    def __init__(self, spec: OCPSpec, f: ca.Function):
        super().__init__(spec)
        self.ocp = MultipleShootingOCP(spec, f)

    def _plan(self, x, guess):
        res = self.ocp.solve(x, self.goal, guess)
        return res.plan, res.status, res.solver_time, res.iterations, 1, _usable(res)


class LTVController(MPCController):
    """SQP with the learned A, B as constraint Jacobians (see the module docstring)."""

    def __init__(self, spec: OCPSpec, AB: ca.Function, sqp_iterations: int = 2, step_tolerance: float = 1e-4,
                 x_offset: np.ndarray | None = None):
        super().__init__(spec)
        self.x_offset = np.zeros((spec.nx, 1)) if x_offset is None else np.asarray(x_offset, float).reshape(-1, 1)
        self.ocp = MultipleShootingOCP(spec, None)
        self.AB_map = AB.map(spec.horizon)
        self.sqp_iterations, self.step_tolerance = sqp_iterations, step_tolerance

    def linearize(self, plan: Plan) -> tuple:
        """f_bar, A, B along the plan's first N nodes, from one mapped network call."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        X_bar, U_bar = plan.X[:, :N], plan.U
        A_all, B_all = self.AB_map(X_bar, U_bar)
        A = np.array(A_all).reshape((nx, N, nx)).transpose(1, 0, 2)  # (N, nx, nx)
        B = np.array(B_all).reshape((nx, N, nu)).transpose(1, 0, 2)  # (N, nx, nu)
        F_bar = np.einsum("kij,jk->ik", A, X_bar - self.x_offset) + np.einsum("kij,jk->ik", B, U_bar)
        return X_bar, U_bar, F_bar, A, B

    def _plan(self, x, guess):
        plan, total_time, total_iters, status, solves = guess, 0.0, 0, "no_solve", 0
        for _ in range(self.sqp_iterations):
            lin = self.linearize(plan)
            if not all(np.all(np.isfinite(a)) for a in lin):
                return plan, "NonFinite_Linearization", total_time, total_iters, solves, False
            res = self.ocp.solve(x, self.goal, plan, lin)
            solves += 1
            total_time += res.solver_time
            total_iters += res.iterations
            status = res.status
            if not _usable(res):
                return plan, status, total_time, total_iters, solves, solves > 1
            step = max(np.max(np.abs(res.plan.X - plan.X)), np.max(np.abs(res.plan.U - plan.U)))
            plan = res.plan
            if step < self.step_tolerance:
                break
        return plan, status, total_time, total_iters, solves, True
