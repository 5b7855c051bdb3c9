"""Receding-horizon control over a multiple-shooting OCP.

Every step: solve from the shifted previous plan (primal and dual warm start), apply the first
control, keep the plan. Two ways to solve, by mode:

- ``NLPController`` (autodiff, fd, structured_nlp): IPOPT on the nonlinear NLP, whatever
  derivatives the dynamics function carries. With the structured function IPOPT sees A and B
  as the constraint Jacobian, which is not the exact one; that is the paper's method taken
  literally, kept measurable as ``structured_nlp``.
- ``LTVController`` (structured): an SQP in which every iteration freezes f, A and B along the
  current plan (one network evaluation per node gives all three), solves the convex LTV QP
  (IPOPT, or HPIPM with ``structured.qp_solver``), and re-linearises along the new plan, up to
  ``sqp_iterations`` times per step.
  Its fixed points satisfy the learned nonlinear dynamics exactly; only the optimality
  condition uses A, B in place of the exact Jacobian. The same SQP runs on the exact tangent
  (f, df/dx, df/du from autodiff or finite differences: ``autodiff_sqp``, ``fd_sqp``), a
  Gauss-Newton SQP, so the derivative source can be compared with everything else equal.
  With ``structured.exact_fallback`` the structured SQP also holds the exact tangent and
  switches to it for the rest of an MPC step (and ``fallback_hold`` further steps) once an
  iteration on A, B stalls: its fixed points are not KKT points of the learned OCP (docs/studies/structured-sqp.md).
  With ``structured.fallback_tangent: lagged`` (the default) the fallback does not evaluate J at
  every iterate: its QP Jacobian is A, B at the iterate plus the correction J - [A B] taken where
  J was last evaluated (one exact pass at the stall, again whenever the corrected iteration
  stalls), and a hold ends with a retry of A, B only if A, B were within ``stall_ratio`` of J
  there (relative Frobenius gap along the plan); otherwise J is re-taken and the hold renewed.

With ``ocp.plan`` (``planner``, snocp.control.plan) the first step of an episode (and every
``replan_every`` steps) first solves the planner's OCP over the rest of the episode; its states
become the episode's ``reference``, and node k of step t's OCP tracks column t + k of it
(``target``) instead of the goal.

With ``structured.disturbance_gain`` the SQP controllers are offset-free: a constant disturbance
on xdot, filtered from the one-step prediction errors, is added to the learned f along the plan.

A solve that fails (IPOPT error, non-finite numbers) never stops the loop: the controller applies
the shifted previous plan's first control and records the fallback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from snocp.control.buffered import BufferedFunction
from snocp.control.ocp import MultipleShootingOCP, OCPSpec, Plan, SolveResult
from snocp.control.plan import EpisodePlanner
from snocp.control.qp import StageQP
from snocp.model.export import offset_error
from snocp.problem import ModelConfig, StructuredConfig
from snocp.problem.cost import reference

FALLBACK_TANGENTS = ("exact", "lagged")
USABLE_STATUSES = (
    "Solve_Succeeded",
    "Solved_To_Acceptable_Level",
    "Maximum_Iterations_Exceeded",
    "Maximum_CpuTime_Exceeded",
    "Maximum_WallTime_Exceeded",
)


@dataclass
class StepRecord:
    """One MPC step as ``steps.csv`` holds it: the measured state, the applied control, the
    controller's whole call and the solver's share of it (seconds), iterations, the last solve's
    status, and whether the step applied the shifted previous plan because its solve failed."""

    x: np.ndarray
    u: np.ndarray
    step_time: float  # whole controller call, seconds
    solver_time: float  # IPOPT's own time summed over the solves of this step, seconds
    iterations: int  # IPOPT iterations summed over the solves of this step
    status: str
    fallback: bool
    solves: int = 1


def _usable(res: SolveResult) -> bool:
    return res.status in USABLE_STATUSES and np.all(np.isfinite(res.plan.X)) and np.all(np.isfinite(res.plan.U))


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
        self.reference: np.ndarray | None = None  # (nx, T): the goal of each step of the episode
        self.control_reference: np.ndarray | None = None  # (nu, T'): the control of each step (plan.track_controls)
        self.u_target: np.ndarray | None = None  # (nu,): this step's steady-state control (target_control)
        self.planner: EpisodePlanner | None = None  # ocp.plan: plans of the rest of the episode (snocp.control.plan)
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
        plan_time = plan_iterations = 0
        if self.planner is not None and self.planner.due(step):
            plan_time, plan_iterations = self._plan_episode(x, step)
        if mem.plan is not None:
            guess = self.ocp.shift(mem.plan)
        else:
            guess = self._first_guess if self._first_guess is not None else self.ocp.initial_plan(x)
            guess = Plan(guess.X.copy(), guess.U.copy())
        guess.X[:, 0] = x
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
            u = np.clip(np.zeros(self.spec.nu), self.spec.u_lower, self.spec.u_upper)
            mem.plan = self.ocp.initial_plan(x)
        mem.records.append(
            StepRecord(
                x=x.copy(),
                u=u.copy(),
                step_time=time.perf_counter() - t0,
                solver_time=solver_time + plan_time,
                iterations=iters + plan_iterations,
                status=status,
                fallback=fallback,
                solves=solves,
            )
        )
        return u

    def _plan_episode(self, x: np.ndarray, t: int) -> tuple[float, int]:
        """``ocp.plan`` at step t: the plan from x to the episode's end replaces the reference
        from t on, and its first nodes are this step's guess (the tracker starts afresh on it).
        A failed plan keeps the last one (at step 0: the plain goal). Returns the planner's
        solver time and iterations (counted in this step's record)."""
        P, solver_time, iterations = self.planner.solve(x, self.goal, t, self.episode_plan)
        if P is None:
            return solver_time, iterations
        T, N = self.planner.steps, self.spec.horizon
        if self.episode_plan is None:
            self.episode_plan = Plan(np.tile(x.reshape(-1, 1), (1, T + 1)), np.zeros((self.spec.nu, T)))
        self.episode_plan.X[:, t:] = P.X
        self.episode_plan.U[:, t:] = P.U
        self.reference = np.hstack([self.episode_plan.X, self.goal.reshape(-1, 1)])
        if self.planner.track_controls:
            self.control_reference = self.episode_plan.U
        if P.U.shape[1] >= N:
            self._first_guess = Plan(P.X[:, : N + 1].copy(), P.U[:, :N].copy())
            self.memory.plan = None  # the step starts on the new plan, not on the shifted old one
        return solver_time, iterations

    def applied(self, u: np.ndarray) -> None:
        """Record that the plant received ``u`` at the last step instead of the returned control
        (exploration noise, an actuator's own limits): the offset-free estimate then attributes
        the next transition to the control that caused it, not to a disturbance."""
        if self.memory.records:
            self.memory.records[-1].u = np.asarray(u, dtype=float).reshape(self.spec.nu).copy()

    def _plan(self, x: np.ndarray, guess: Plan):
        raise NotImplementedError


class NLPController(MPCController):
    """IPOPT on the nonlinear multiple-shooting NLP with dynamics ``f``."""

    def __init__(self, spec: OCPSpec, f: ca.Function):
        super().__init__(spec)
        self.ocp = MultipleShootingOCP(spec, f)

    def _plan(self, x, guess):
        res = self.ocp.solve(x, self.target(), guess)
        return res.plan, res.status, res.solver_time, res.iterations, 1, _usable(res)


class LTVController(MPCController):
    """SQP with the learned A, B as constraint Jacobians (see the module docstring).

    Each QP step d is globalised by a backtracking line search on the exact-penalty merit
    cost(w) + nu * ||continuity gaps of the learned nonlinear model||_1, which needs forward
    evaluations of the network only. ``first_iterations`` SQP iterations are spent on the first
    step of an episode (when there is no previous plan to shift), ``sqp_iterations`` afterwards.
    """

    def __init__(
        self,
        spec: OCPSpec,
        AB: ca.Function,
        sqp_iterations: int = StructuredConfig.sqp_iterations,
        step_tolerance: float = StructuredConfig.step_tolerance,
        x_offset: np.ndarray | None = None,
        first_iterations: int | None = StructuredConfig.first_iterations,
        line_search: bool = StructuredConfig.line_search,
        exact: ca.Function | None = None,
        stall_ratio: float = StructuredConfig.stall_ratio,
        fallback_hold: int = StructuredConfig.fallback_hold,
        qp_solver: str = StructuredConfig.qp_solver,
        qp_options: dict | None = None,
        fallback_hold_max: int | None = StructuredConfig.fallback_hold_max,
        exact_trials: bool = True,
        AB_horizon: ca.Function | None = None,
        exact_horizon: ca.Function | None = None,
        wrap_indices: tuple = ModelConfig.wrap_indices,
        disturbance_gain: float = StructuredConfig.disturbance_gain,
        disturbance_indices: tuple | None = StructuredConfig.disturbance_indices,
        fallback_tangent: str = StructuredConfig.fallback_tangent,
        certify: bool = False,
        gap_retry: bool = True,
        target_control: bool = StructuredConfig.target_control,
    ):
        """The defaults of the problem's settings are the schema's (``snocp.problem.StructuredConfig``).

        ``AB``: (x, u) -> (A, B), the structured model (f = A (x - x_offset) + B u, the
        ``wrap_indices`` entries of x - x_offset wrapped to [-pi, pi)), or (x, u) -> (f, df/dx,
        df/du), the exact tangent of any dynamics function.

        ``exact`` (optional): the exact tangent (f, df/dx, df/du) of the same model, for the
        globalisation: once an SQP iteration on ``AB`` stalls (its line search finds no merit
        decrease, or its step is not at most ``stall_ratio`` times the previous one), the
        remaining iterations of that MPC step linearise with ``exact`` instead, and so do all
        iterations of the next ``fallback_hold`` MPC steps (then A, B are tried again). Each stall
        of A, B in a row doubles that hold, up to ``fallback_hold_max`` steps (None: no doubling);
        a step on A, B without a stall resets it.

        ``fallback_tangent``: the fallback's QP Jacobian. "exact": J at every iterate (its trial
        points on the exact tangent, ``exact_trials``). "lagged": A, B at the iterate plus
        E = J - [A B] from the last exact evaluation (the trial points on the cheap A, B pass; E
        moves with the plan's nodes from step to step like the linearisation itself); J is
        evaluated again where an iteration on the corrected tangent stalls (by the same test as
        on A, B), so the iteration only relies on E where it contracts, and near a fixed point
        the exact merit's line search fails on a stale E and re-takes J (the test: it reaches the
        exact SQP's plan to 1e-6). ``gap_retry`` (lagged): when a hold ends, A, B are retried
        only if the relative gap ||E||_F / ||J||_F along the plan at the last exact evaluation is
        at most ``stall_ratio`` (the contraction the stall test demands); otherwise J is re-taken
        at the shifted plan and the hold starts again, a stall predicted instead of paid for.
        ``certify`` (lagged): an MPC step that converges on the corrected tangent re-takes J and
        solves once more (exact fixed points in every step; measured 1.6x slower, off).

        ``qp_solver``: "ipopt" (the NLP's IPOPT on the LTV QP) or "hpipm" (``snocp.control.qp``, the same QP
        in stage order for HPIPM's Riccati-based interior point; ``qp_options`` go to it).

        ``AB_horizon`` (optional): ``AB`` on the whole horizon at once, (X, U) -> the outputs of
        ``AB.map(horizon)`` (``export.ab_horizon_function``: one batched pass per subnet), used
        for the horizon-wide passes in place of the mapped ``AB``; ``exact_horizon`` the same for
        ``exact`` (``export.tangent_horizon_function``).

        ``disturbance_gain`` g > 0 makes the MPC offset-free: a constant additive disturbance d on
        the learned xdot, estimated at every step from the last step's one-step prediction error,
        d <- (1 - g) d + g ((x - x_prev) / dt - f(x_prev, u_prev)) (on the ``disturbance_indices``
        entries of the state, None: all; the others stay 0), is added to f along the whole
        horizon: the QP's F_bar and the merit's gaps. d starts at 0 in every episode."""
        super().__init__(spec)
        if AB.n_out() not in (2, 3):
            raise ValueError(f"LTVController: expected (x, u) -> (A, B) or (f, A, B), got {AB.n_out()} outputs")
        for name, fn, n_out in (("AB_horizon", AB_horizon, AB.n_out()), ("exact_horizon", exact_horizon, 3)):
            if fn is not None and (fn.n_out() != n_out or fn.size2_in(0) != spec.horizon):
                raise ValueError(
                    f"LTVController: {name} must give the {n_out} outputs of the per-node function "
                    f"on {spec.horizon} columns"
                )
        if exact_horizon is not None and exact is None:
            raise ValueError("LTVController: exact_horizon without exact")
        self.tangent = AB.n_out() == 3
        self.x_offset = np.zeros((spec.nx, 1)) if x_offset is None else np.asarray(x_offset, float).reshape(-1, 1)
        self.wrap_indices = tuple(wrap_indices)
        self.ocp = MultipleShootingOCP(spec, None)
        if qp_solver == "ipopt":
            self.qp = self.ocp
        elif qp_solver == "hpipm":
            self.qp = StageQP(spec, qp_options)
        else:
            raise ValueError(f"LTVController: unknown qp_solver {qp_solver!r} (expected 'ipopt' or 'hpipm')")
        # Every per-step call goes through a function buffer (no DM conversion: snocp.control.buffered).
        horizon_pass = AB.map(spec.horizon) if AB_horizon is None else AB_horizon
        self.AB_map = BufferedFunction(horizon_pass)
        self.sqp_iterations, self.step_tolerance = sqp_iterations, step_tolerance
        self.first_iterations = first_iterations or sqp_iterations
        self.line_search = line_search
        self.nu_penalty = 1.0
        self.AB_pair = BufferedFunction(AB.map(2))
        self._trial_fn = BufferedFunction(self._trial_function(horizon_pass, not self.tangent))
        self._carry = None  # (plan, its linearisation, on the exact tangent?, its d) of the last step
        self.exact_map = self.exact_pair = self._trial_exact_fn = None
        if exact is not None:
            exact_pass = exact.map(spec.horizon) if exact_horizon is None else exact_horizon
            self.exact_map, self.exact_pair = BufferedFunction(exact_pass), BufferedFunction(exact.map(2))
            self._trial_exact_fn = BufferedFunction(self._trial_function(exact_pass, False))
        self.stall_ratio = stall_ratio
        self.exact_iterations = 0  # SQP iterations taken on the exact tangent (globalisation)
        self.fallback_hold = fallback_hold
        self.fallback_hold_max = max(fallback_hold, fallback_hold_max or 0)
        self.exact_trials = exact_trials  # line-search trial points on the exact tangent while it holds
        if fallback_tangent not in FALLBACK_TANGENTS:
            raise ValueError(
                f"LTVController: fallback_tangent must be one of {FALLBACK_TANGENTS}, got {fallback_tangent!r}"
            )
        self.fallback_tangent = fallback_tangent
        self.certify = certify
        self.gap_retry = gap_retry
        self._gap = None  # lagged: ||J - [A B]|| / ||J|| along the plan at the last J
        self.exact_evaluations = 0  # horizon passes of the exact tangent (the fallback's cost)
        self._E = self._E_at = None  # lagged: J - [A B] along the plan, and the nodes it was taken at
        self._hold = 0  # MPC steps still to start on the fallback (exact or lagged tangent)
        self._next_hold = fallback_hold  # the hold after the next stall
        self.disturbance_gain = float(disturbance_gain)
        self._d_mask = np.ones(spec.nx)
        if disturbance_indices is not None:
            self._d_mask = np.zeros(spec.nx)
            self._d_mask[list(disturbance_indices)] = 1.0
        self.d = np.zeros(spec.nx)  # the disturbance estimate added to the learned xdot
        self.target_control = bool(target_control)

    def reset(self, goal: np.ndarray, reference: np.ndarray | None = None, guess: Plan | None = None) -> None:
        super().reset(goal, reference, guess)
        self.nu_penalty = 1.0
        self._hold = 0
        self._next_hold = self.fallback_hold
        self._carry = None
        self._E = self._E_at = None
        self._gap = None
        self.d = np.zeros(self.spec.nx)

    def _update_disturbance(self, x: np.ndarray) -> None:
        """The filtered one-step prediction error of the last step's transition (offset-free MPC)."""
        if self.disturbance_gain <= 0 or not self.memory.records:
            return
        prev = self.memory.records[-1]
        X2, U2 = np.tile(prev.x.reshape(-1, 1), (1, 2)), np.tile(prev.u.reshape(-1, 1), (1, 2))
        f = self._assemble(self.AB_pair(X2, U2), X2, U2, False, with_d=False)[2][:, 0]
        r = (x - prev.x) / self.spec.dt - f
        if np.all(np.isfinite(r)):
            self.d = (1.0 - self.disturbance_gain) * self.d + self.disturbance_gain * self._d_mask * r

    def steady_control(self, iterations: int = 3) -> np.ndarray:
        """The control that holds the goal under the model plus the disturbance estimate
        (``structured.target_control``; offset-free MPC's target calculation): u_s minimising
        ||f(goal, u_s) + d||^2 on the disturbance rows (all rows without ``disturbance_indices``),
        by Gauss-Newton on B from u = 0 (one step is exact for a control-affine model), clipped to
        the control bounds. Costing u - u_s instead of u, the OCP no longer trades the goal against
        the torque that holding it takes (a push, a learned spring): on the 10-link chain, with d
        on every row, the final error median over 80 held-out episodes went 0.0259 -> 0.0154
        (docs/studies/chain-n10.md)."""
        rows = np.flatnonzero(self._d_mask)
        X2 = np.tile(self.goal.reshape(-1, 1), (1, 2))
        u = np.zeros(self.spec.nu)
        for _ in range(iterations):
            U2 = np.tile(u.reshape(-1, 1), (1, 2))
            _, _, F, _, B = self._assemble(self.AB_pair(X2, U2), X2, U2, False)
            step = np.linalg.lstsq(B[0][rows], F[rows, 0], rcond=None)[0]
            u_next = np.clip(u - step, self.spec.u_lower, self.spec.u_upper)
            if not np.all(np.isfinite(u_next)):
                return u
            done = np.max(np.abs(u_next - u)) <= 1e-9 * (1.0 + np.max(np.abs(u)))
            u = u_next
            if done:
                break
        return u

    def linearize(self, plan: Plan, exact: bool = False) -> tuple:
        """f_bar, A, B along the plan's first N nodes, from one call on the whole horizon
        (``exact``: with the exact tangent function)."""
        X_bar, U_bar = plan.X[:, : self.spec.horizon], plan.U
        self.exact_evaluations += exact
        out = (self.exact_map if exact else self.AB_map)(X_bar, U_bar)
        return self._assemble(out, X_bar, U_bar, exact)

    def _assemble(self, out, X_bar: np.ndarray, U_bar: np.ndarray, exact: bool, with_d: bool = True) -> tuple:
        nx, nu, N = self.spec.nx, self.spec.nu, X_bar.shape[1]
        A = out[-2].reshape((nx, N, nx)).transpose(1, 0, 2)  # (N, nx, nx)
        B = out[-1].reshape((nx, N, nu)).transpose(1, 0, 2)  # (N, nx, nu)
        if self.tangent or exact:
            F_bar = out[0].reshape((nx, N))
        else:
            dX = offset_error(X_bar, self.x_offset, self.wrap_indices)
            F_bar = np.einsum("kij,jk->ik", A, dX) + np.einsum("kij,jk->ik", B, U_bar)
        if with_d and self.disturbance_gain > 0:
            F_bar = F_bar + self.d[:, None]
        return X_bar, U_bar, F_bar, A, B

    def _trial_function(self, mapped: ca.Function, structured: bool) -> ca.Function:
        """One call per line-search trial point (X, U[, S], goal) -> (f, A, B along its first N
        nodes, its cost): the linearisation the next iteration needs and the merit's cost term,
        without a second call from Python (each costs ~40 us of overhead here)."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        X, U, goal = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("goal", nx + nu, N + 1)
        ins = [X, U, goal] + ([ca.MX.sym("S", nx, N)] if self.ocp.soft else [])
        out = mapped(X[:, :N], U)
        if structured:  # f = A (x - x_o) + B u, node by node
            A_k, B_k = ca.MX.sym("A", nx, nx), ca.MX.sym("B", nx, nu)
            dx, u = ca.MX.sym("dx", nx), ca.MX.sym("u", nu)
            f = ca.Function("f", [A_k, B_k, dx, u], [ca.mtimes(A_k, dx) + ca.mtimes(B_k, u)]).map(N)
            out = [f(out[0], out[1], offset_error(X[:, :N], self.x_offset, self.wrap_indices), U), out[0], out[1]]
        cost = self.ocp._cost_fn(*ins[:2], goal, *ins[3:])
        return ca.Function("trial", ins, list(out) + [cost])

    def _trial(self, plan: Plan, exact: bool) -> tuple[tuple, float]:
        """(f_bar, A, B along the plan, the plan's cost) from one call of the trial function."""
        args = [plan.X, plan.U, reference(self.target(), self.spec.horizon, self.spec.nx + self.spec.nu)]
        if self.ocp.soft:
            args.append(plan.S if plan.S is not None else np.zeros((self.spec.nx, self.spec.horizon)))
        self.exact_evaluations += exact
        out = (self._trial_exact_fn if exact else self._trial_fn)(*args)
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        A = out[1].reshape((nx, N, nx)).transpose(1, 0, 2)
        B = out[2].reshape((nx, N, nu)).transpose(1, 0, 2)
        F = out[0].reshape((nx, N))
        if self.disturbance_gain > 0:
            F = F + self.d[:, None]
        return (plan.X[:, :N], plan.U, F, A, B), float(out[3])

    def _shifted_linearization(
        self, guess: Plan, previous: tuple, exact: bool = False, previous_d: np.ndarray | None = None
    ) -> tuple:
        """The linearisation along the shifted plan from the one the last step accepted: nodes
        1..N-2 are that step's nodes 2..N-1 (the same points), so only node 0 (the measured state)
        and node N-1 (the repeated end of the plan) are evaluated: one network pass on 2 nodes
        instead of N (``exact``: ``previous`` and the two nodes on the exact tangent;
        ``previous_d``: the disturbance estimate in ``previous``'s f, replaced by the current one)."""
        N = self.spec.horizon
        X_bar, U_bar = guess.X[:, :N], guess.U
        ends = (self.exact_pair if exact else self.AB_pair)(X_bar[:, [0, N - 1]], U_bar[:, [0, N - 1]])
        _, _, F2, A2, B2 = self._assemble(ends, X_bar[:, [0, N - 1]], U_bar[:, [0, N - 1]], exact)
        _, _, F, A, B = previous
        if previous_d is not None and self.disturbance_gain > 0:
            F = F + (self.d - previous_d)[:, None]
        F = np.hstack([F2[:, :1], F[:, 2:], F2[:, 1:]])
        A = np.concatenate([A2[:1], A[2:], A2[1:]])
        B = np.concatenate([B2[:1], B[2:], B2[1:]])
        return X_bar, U_bar, F, A, B

    def merit(self, plan: Plan, x: np.ndarray, F: np.ndarray, cost: float | None = None) -> float:
        """cost + nu * L1 norm of the continuity gaps under the learned nonlinear dynamics
        (``F``: the learned xdot along the plan, from ``linearize``; ``cost``: the plan's cost if
        known)."""
        gaps = plan.X[:, 1:] - plan.X[:, :-1] - self.spec.dt * F
        cost = self.ocp.cost(plan, self.target()) if cost is None else cost
        return cost + self.nu_penalty * (np.abs(gaps).sum() + np.abs(plan.X[:, 0] - x).sum())

    def _plan(self, x, guess):
        self._update_disturbance(x)
        if self.target_control:
            self.u_target = self.steady_control()
        plan, total_time, total_iters, status, solves = guess, 0.0, 0, "no_solve", 0
        iterations = self.first_iterations if self.memory.plan is None else self.sqp_iterations
        exact = self.exact_map is not None and self._hold > 0
        lagged = self.exact_map is not None and self.fallback_tangent == "lagged"
        ab_here, refresh = None, False  # lagged: the pure A, B at the plan; J wanted at the plan
        predicted = (
            lagged
            and not exact
            and self.gap_retry
            and self._E is not None
            and self._gap is not None
            and self._gap > self.stall_ratio
        )
        if predicted:
            # The hold is over, but A, B were as far from J as the stall test tolerates at the last
            # J (relative gap > stall_ratio, the contraction the SQP demands): a retry on A, B is
            # predicted to stall, so hold again, with J re-taken here instead of after a stall.
            exact, refresh = True, True
        started_on_AB, stalled = not exact, False
        self._hold = max(0, self._hold - 1)
        if predicted:
            self._hold = self._next_hold
            self._next_hold = min(2 * self._next_hold, self.fallback_hold_max)
        lin, lin_exact, last_step = None, False, np.inf
        carry, self._carry = self._carry, None
        E, E_at = self._E, self._E_at
        self._E = self._E_at = None
        if (
            carry is not None
            and carry[0] is self.memory.plan
            and carry[1] is not None
            and carry[2] == exact
            and self.spec.horizon >= 3
            and not refresh
        ):
            lin, lin_exact = self._shifted_linearization(plan, carry[1], exact, carry[3]), exact
            if lagged and exact and E is not None:
                self._E, self._E_at = self._shifted_correction(E, E_at)
        if lagged and exact and lin is not None and (self._E is None or refresh):
            lin = None  # a fallback step with no correction at hand: J here
        for it in range(iterations):
            if exact and lagged:
                if lin is None:
                    if refresh or self._E is None or ab_here is None:
                        lin = self._refresh(plan, ab_here)
                    else:
                        lin = self._corrected(ab_here)
                lin_exact, refresh = True, False
                lin_fresh = self._drift(plan) < self.step_tolerance  # J (to tolerance) at this plan
            elif lin is None or (exact and not lin_exact):
                lin, lin_exact = self.linearize(plan, exact), exact
            if not all(np.all(np.isfinite(a)) for a in lin):
                return plan, "NonFinite_Linearization", total_time, total_iters, solves, solves > 0
            res = self.qp.solve(x, self.target(), plan, lin)
            solves += 1
            self.exact_iterations += exact
            total_time += res.solver_time
            total_iters += res.iterations
            status = res.status
            if not _usable(res):
                return plan, status, total_time, total_iters, solves, solves > 1
            lin_here, new, lin, decreased = lin, res.plan, None, True
            if self.line_search:
                # Trial points are linearised on this iteration's tangent (A, B, or the exact one
                # after a fallback), so the accepted one's serves the next iteration as it is.
                # Lagged: on A, B; the next iteration adds the correction (or re-evaluates J).
                on_exact = exact and self.exact_trials and not lagged
                new, lin, decreased = self._line_search(plan, res.plan, x, lin_here[2], on_exact, res.guess_cost)
                lin_exact = on_exact
            step = max(np.max(np.abs(new.X - plan.X)), np.max(np.abs(new.U - plan.U)))
            plan = new
            if exact and lagged:
                ab_here, lin = lin, None  # (None without a line search: evaluated afresh)
            if step < self.step_tolerance:
                if exact and lagged and self.certify and not lin_fresh and it + 1 < iterations:
                    refresh = True  # converged on a lagged tangent: confirm on J at this plan
                    last_step = np.inf
                    continue
                break
            if exact and lagged and not lin_fresh and (not decreased or step > self.stall_ratio * last_step):
                refresh = True  # the lagged tangent stalls: J at the new plan
            if self.exact_map is not None and not exact and (not decreased or step > self.stall_ratio * last_step):
                exact = stalled = True  # stalled on A, B: finish this MPC step on the exact tangent
                self._hold = self._next_hold
                self._next_hold = min(2 * self._next_hold, self.fallback_hold_max)
                if lagged:
                    ab_here, lin, refresh = lin, None, True
            last_step = step
        if exact and lagged and lin is None:
            if self._E is not None and ab_here is not None and not refresh:
                lin, lin_exact = self._corrected(ab_here), True
            else:  # (a pending refresh: the next step starts on J)
                self._E = self._E_at = None
        if started_on_AB and not stalled:
            self._next_hold = self.fallback_hold
        self._carry = (plan, lin, lin_exact, self.d.copy())
        return plan, status, total_time, total_iters, solves, True

    def _refresh(self, plan: Plan, ab: tuple | None = None) -> tuple:
        """Lagged fallback: the exact tangent J along the plan, and the correction J - [A B] there
        (``ab``: the A, B linearisation at the plan if known; else evaluated too)."""
        J = self.linearize(plan, exact=True)
        if ab is None:
            ab = self.linearize(plan)
        N = self.spec.horizon
        self._E = (J[3] - ab[3], J[4] - ab[4])
        self._E_at = (plan.X[:, :N].copy(), plan.U.copy())
        gap = np.sqrt(np.sum(self._E[0] ** 2) + np.sum(self._E[1] ** 2))
        self._gap = float(gap / max(np.sqrt(np.sum(J[3] ** 2) + np.sum(J[4] ** 2)), 1e-300))
        return J

    @staticmethod
    def _shifted_correction(E: tuple, E_at: tuple) -> tuple[tuple, tuple]:
        """The correction for the shifted plan: it rides along with the nodes it was taken at
        (node k of the shifted plan is node k + 1 of the last), the two new nodes copying their
        neighbours' (their linearisation itself is exact: ``_shifted_linearization``)."""
        return (
            tuple(np.concatenate([e[1:], e[-1:]]) for e in E),
            tuple(np.hstack([a[:, 1:], a[:, -1:]]) for a in E_at),
        )

    def _corrected(self, ab: tuple) -> tuple:
        """A, B at the plan plus the lagged correction: J at the nodes it was taken at, moved by
        the change of A, B since (f itself is the learned model's, exact)."""
        X, U, F, A, B = ab
        return X, U, F, A + self._E[0], B + self._E[1]

    def _drift(self, plan: Plan) -> float:
        """How far the plan's nodes are from those the correction was taken at (inf-norm)."""
        if self._E_at is None:
            return np.inf
        N = self.spec.horizon
        return max(np.max(np.abs(plan.X[:, :N] - self._E_at[0])), np.max(np.abs(plan.U - self._E_at[1])))

    def _line_search(
        self, plan: Plan, target: Plan, x: np.ndarray, F: np.ndarray, exact: bool = False, cost: float | None = None
    ) -> tuple[Plan, tuple, bool]:
        """Backtrack from the full QP step until the merit decreases (at most 5 halvings).
        Returns the accepted plan, its linearisation (reused by the next SQP iteration) and
        whether the merit decreased (False: the last, shortest candidate is returned)."""
        nx, N = self.spec.nx, self.spec.horizon
        lam = target.lam_g[nx : nx * (N + 1)] if target.lam_g is not None else np.zeros(1)
        self.nu_penalty = max(self.nu_penalty, 1.1 * float(np.max(np.abs(lam))))
        plan = Plan(
            plan.X.copy(),
            plan.U.copy(),
            plan.lam_g,
            plan.lam_x,
            None if target.S is None else (plan.S if plan.S is not None else np.zeros_like(target.S)),
        )
        plan.X[:, 0] = x
        m0 = self.merit(plan, x, F, cost)  # cost: the plan's, if the QP call computed it
        t = 1.0
        for _ in range(6):
            cand = Plan(
                plan.X + t * (target.X - plan.X),
                plan.U + t * (target.U - plan.U),
                target.lam_g,
                target.lam_x,
                None if target.S is None else plan.S + t * (target.S - plan.S),
            )
            lin, cost = self._trial(cand, exact)
            if self.merit(cand, x, lin[2], cost) < m0:
                return cand, lin, True
            t *= 0.5
        return cand, lin, False
