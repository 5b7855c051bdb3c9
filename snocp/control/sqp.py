"""The SQP modes' controller: an SQP on a linearisation of the dynamics along the current plan.

Every iteration freezes f, A and B along the current plan (one network evaluation per node gives
all three: snocp.control.linearization), solves the convex LTV QP (IPOPT, or HPIPM with
``structured.qp_solver``: snocp.control.qp), and re-linearises along the new plan, up to
``sqp_iterations`` times per MPC step (``first_iterations`` on the first step of an episode, when
there is no previous plan to shift). Each QP step is globalised by a backtracking line search on
the exact-penalty merit cost(w) + nu * ||continuity gaps of the learned nonlinear model||_1, which
needs forward evaluations of the network only.

On the structured model (``structured``) the QP's Jacobians are the learned A, B: its fixed points
satisfy the learned nonlinear dynamics exactly; only the optimality condition uses A, B in place of
the exact Jacobian. The same SQP runs on the exact tangent (f, df/dx, df/du from autodiff or finite
differences: ``autodiff_sqp``, ``fd_sqp``), a Gauss-Newton SQP, so the derivative source can be
compared with everything else equal. With ``structured.exact_fallback`` the structured SQP also
holds the exact tangent and switches to it where an iteration on A, B stalls (snocp.control.fallback).

With ``structured.disturbance_gain`` the SQP is offset-free: the controller's ``estimator``
(snocp.control.estimator) is added to the learned f along the plan (the QP's F_bar and the merit's
gaps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np

from snocp.control.estimator import OffsetFree, OffsetFreeOptions
from snocp.control.fallback import Fallback, shifted_correction
from snocp.control.linearization import HorizonPass, Linearizer
from snocp.control.mpc import MPCController, StepOutcome, usable
from snocp.control.ocp import Linearization, MultipleShootingOCP, OCPSpec, Plan, SolveResult
from snocp.control.qp import StageQP
from snocp.problem import QP_SOLVERS, ModelConfig, StructuredConfig, default
from snocp.problem.cost import reference


def _structured(name: str) -> Any:
    return default(StructuredConfig, name)


@dataclass(frozen=True)
class SQPOptions:
    """The SQP's settings: the problem's ``structured`` and ``model`` sections (:meth:`from_config`;
    each default is the schema's), and three that no problem file sets.

    ``state_offset``, ``wrap_indices``: the structured model's x_o and wrapped entries (f = A (x -
    x_o) + B u). ``exact_trials``: the exact fallback's line-search trial points on the exact
    tangent. ``certify`` (lagged fallback): an MPC step that converges on the corrected tangent
    re-takes J and solves once more (exact fixed points in every step; measured 1.6x slower, off).
    ``gap_retry``: the lagged fallback's prediction of a stall at the end of a hold
    (snocp.control.fallback)."""

    sqp_iterations: int = _structured("sqp_iterations")
    first_iterations: int | None = _structured("first_iterations")
    step_tolerance: float = _structured("step_tolerance")
    line_search: bool = _structured("line_search")
    stall_ratio: float = _structured("stall_ratio")
    fallback_hold: int = _structured("fallback_hold")
    fallback_hold_max: int | None = _structured("fallback_hold_max")
    fallback_tangent: str = _structured("fallback_tangent")
    qp_solver: str = _structured("qp_solver")  # "ipopt" (the NLP's IPOPT on the LTV QP) or "hpipm"
    qp_options: dict = field(default_factory=lambda: _structured("qp_options"))  # hpipm's (snocp.control.qp)
    offset_free: OffsetFreeOptions = field(default_factory=OffsetFreeOptions)
    state_offset: tuple | None = default(ModelConfig, "state_offset")
    wrap_indices: tuple = default(ModelConfig, "wrap_indices")
    exact_trials: bool = True
    certify: bool = False
    gap_retry: bool = True

    @classmethod
    def from_config(cls, structured: StructuredConfig, model: ModelConfig) -> SQPOptions:
        """The options of a problem's ``structured`` and ``model`` sections."""
        return cls(
            sqp_iterations=structured.sqp_iterations,
            first_iterations=structured.first_iterations,
            step_tolerance=structured.step_tolerance,
            line_search=structured.line_search,
            stall_ratio=structured.stall_ratio,
            fallback_hold=structured.fallback_hold,
            fallback_hold_max=structured.fallback_hold_max,
            fallback_tangent=structured.fallback_tangent,
            qp_solver=structured.qp_solver,
            qp_options=structured.qp_options,
            offset_free=OffsetFreeOptions.from_config(structured),
            state_offset=model.state_offset,
            wrap_indices=model.wrap_indices,
        )


class QPSolver(Protocol):
    """The LTV QP's solver: ``MultipleShootingOCP`` in its linearised form (IPOPT) or ``StageQP``."""

    def solve(
        self, x_init: np.ndarray, x_goal: np.ndarray, guess: Plan, linearization: Linearization
    ) -> SolveResult: ...


@dataclass
class _Step:
    """One MPC step's SQP state, iteration to iteration."""

    plan: Plan  # the current iterate
    exact: bool  # linearising on the fallback tangent
    lagged: bool  # the fallback tangent is A, B plus the lagged correction
    started_on_AB: bool
    refresh: bool = False  # lagged: J wanted at the plan
    lin: Linearization | None = None  # the linearisation at the plan, if at hand
    lin_exact: bool = False  # ... on the exact (or corrected) tangent
    lin_fresh: bool = False  # lagged: the correction was taken at this plan (to tolerance)
    ab_here: Linearization | None = None  # lagged: the pure A, B at the plan
    last_step: float = np.inf
    stalled: bool = False  # stalled on A, B in this step
    solver_time: float = 0.0
    iterations: int = 0
    status: str = "no_solve"
    solves: int = 0

    def outcome(self, status: str, ok: bool, converged: bool = False) -> StepOutcome:
        return StepOutcome(self.plan, status, self.solver_time, self.iterations, self.solves, ok, converged)


class SQPController(MPCController):
    """The SQP of the module docstring on the derivative source ``AB``: (x, u) -> (A, B), the
    structured model, or (x, u) -> (f, df/dx, df/du), the exact tangent of any dynamics function.

    ``exact`` (optional): the exact tangent (f, df/dx, df/du) of the same model, the fallback of
    the globalisation (snocp.control.fallback). ``AB_horizon`` (optional): ``AB`` on the whole
    horizon at once, (X, U) -> the outputs of ``AB.map(horizon)``, used for the horizon-wide
    passes in place of the mapped ``AB``: a CasADi Function (``export.ab_horizon_function``: one
    batched pass per subnet) or a numpy pass on any number of nodes, then used for the two-node
    passes too (``netpass.NetPass.ab``); ``exact_horizon`` the same for ``exact``
    (``export.tangent_horizon_function``, ``netpass.NetPass.tangent``)."""

    def __init__(
        self,
        spec: OCPSpec,
        AB: ca.Function,
        options: SQPOptions | None = None,
        exact: ca.Function | None = None,
        AB_horizon: HorizonPass = None,
        exact_horizon: HorizonPass = None,
    ):
        super().__init__(spec)
        o = self.options = options if options is not None else SQPOptions()
        self.ocp = MultipleShootingOCP(spec, None)
        self.qp: QPSolver
        if o.qp_solver == "ipopt":
            self.qp = self.ocp
        elif o.qp_solver == "hpipm":
            self.qp = StageQP(spec, o.qp_options)
        else:
            raise ValueError(f"SQPController: unknown qp_solver {o.qp_solver!r} (expected one of {QP_SOLVERS})")
        offset = None if o.state_offset is None else np.asarray(o.state_offset, float)
        self.linearizer = Linearizer(self.ocp, AB, exact, AB_horizon, exact_horizon, offset, o.wrap_indices)
        self.first_iterations = o.first_iterations or o.sqp_iterations  # (None: as many as every step)
        self.nu_penalty = 1.0
        self.fallback = Fallback(o.fallback_hold, o.fallback_hold_max, o.fallback_tangent, o.stall_ratio, o.gap_retry)
        self.exact_iterations = 0  # SQP iterations taken on the exact tangent (globalisation)
        # (plan, its linearisation, on the exact tangent?, the d in it) of the last step
        self._carry: tuple[Plan, Linearization | None, bool, np.ndarray] | None = None
        self.offset_free = OffsetFree(spec, o.offset_free, self.linearizer.point)
        self.estimator = self.offset_free

    @property
    def exact_evaluations(self) -> int:
        """Horizon passes of the exact tangent (the fallback's cost)."""
        return self.linearizer.exact_evaluations

    def reset(self, goal: np.ndarray, reference: np.ndarray | None = None, guess: Plan | None = None) -> None:
        super().reset(goal, reference, guess)
        self.nu_penalty = 1.0
        self.fallback.reset()
        self.linearizer.reset()
        self._carry = None

    # ------------------------------------------------------------------------- linearisations
    def linearize(self, plan: Plan, exact: bool = False) -> Linearization:
        """f_bar (with the disturbance estimate), A, B along the plan's first N nodes, from one
        call on the whole horizon (``exact``: with the exact tangent function)."""
        X, U, F, A, B = self.linearizer.along(plan, exact)
        return X, U, self.offset_free.add(F), A, B

    def _trial(self, plan: Plan, exact: bool) -> tuple[Linearization, float]:
        """(f_bar, A, B along the plan, the plan's cost) from one call of the trial function."""
        goal = reference(self.target(), self.spec.horizon, self.spec.nx + self.spec.nu)
        (X, U, F, A, B), cost = self.linearizer.trial(plan, goal, exact)
        return (X, U, self.offset_free.add(F), A, B), cost

    def _shifted_linearization(
        self, guess: Plan, previous: Linearization, exact: bool = False, previous_d: np.ndarray | None = None
    ) -> Linearization:
        """The linearisation along the shifted plan from the one the last step accepted: nodes
        1..N-2 are that step's nodes 2..N-1 (the same points), so only node 0 (the measured state)
        and node N-1 (the repeated end of the plan) are evaluated: one network pass on 2 nodes
        instead of N (``exact``: ``previous`` and the two nodes on the exact tangent;
        ``previous_d``: the disturbance estimate in ``previous``'s f, replaced by the current one)."""
        N = self.spec.horizon
        X_bar, U_bar = guess.X[:, :N], guess.U
        _, _, F2, A2, B2 = self.linearizer.pair(X_bar[:, [0, N - 1]], U_bar[:, [0, N - 1]], exact)
        F2 = self.offset_free.add(F2)
        _, _, F, A, B = previous
        if previous_d is not None and self.offset_free.active:
            F = F + (self.offset_free.d - previous_d)[:, None]
        F = np.hstack([F2[:, :1], F[:, 2:], F2[:, 1:]])
        A = np.concatenate([A2[:1], A[2:], A2[1:]])
        B = np.concatenate([B2[:1], B[2:], B2[1:]])
        return X_bar, U_bar, F, A, B

    def _refresh(self, plan: Plan, ab: Linearization | None = None) -> Linearization:
        """Lagged fallback: the exact tangent J along the plan, and the correction J - [A B] there
        (``ab``: the A, B linearisation at the plan if known; else evaluated too)."""
        J = self.linearize(plan, exact=True)
        if ab is None:
            ab = self.linearize(plan)
        self.fallback.take(J, ab, plan)
        return J

    # ------------------------------------------------------------------------- one MPC step
    def _solve_step(self, x: np.ndarray, guess: Plan) -> StepOutcome:
        """Up to ``first_iterations`` (the episode's first step) or ``sqp_iterations`` SQP
        iterations from ``guess``; a QP that fails ends the step (usable if an earlier one was)."""
        s = self._begin(guess)
        iterations = self.first_iterations if self.memory.plan is None else self.options.sqp_iterations
        converged = False
        for it in range(iterations):
            lin = self._tangent(s)
            if not all(np.all(np.isfinite(a)) for a in lin):
                return s.outcome("NonFinite_Linearization", s.solves > 0)
            res = self.qp.solve(x, self.target(), s.plan, lin)
            s.solves += 1
            self.exact_iterations += s.exact
            s.solver_time += res.solver_time
            s.iterations += res.iterations
            s.status = res.status
            if not usable(res):
                return s.outcome(s.status, s.solves > 1)
            if self._advance(s, res, x, lin, more=it + 1 < iterations):
                converged = True
                break
        self._end(s)
        return s.outcome(s.status, True, converged)

    def _begin(self, guess: Plan) -> _Step:
        """The step's start: on A, B or on the fallback (snocp.control.fallback), and from the
        last step's linearisation, shifted, where the step continues from its plan."""
        fb, available = self.fallback, self.linearizer.has_exact
        exact, refresh, kept = fb.begin(available)
        lagged = available and fb.lagged
        s = _Step(plan=guess, exact=exact, lagged=lagged, started_on_AB=not exact, refresh=refresh)
        carry, self._carry = self._carry, None
        if (
            carry is not None
            and carry[0] is self.memory.plan
            and carry[1] is not None
            and carry[2] == exact
            and self.spec.horizon >= 3
            and not refresh
        ):
            s.lin, s.lin_exact = self._shifted_linearization(guess, carry[1], exact, carry[3]), exact
            if lagged and exact and kept is not None:
                fb.E, fb.E_at = shifted_correction(*kept)
        if lagged and exact and s.lin is not None and (fb.E is None or refresh):
            s.lin = None  # a fallback step with no correction at hand: J here
        return s

    def _tangent(self, s: _Step) -> Linearization:
        """This iteration's QP linearisation at the plan."""
        lin = s.lin
        if s.exact and s.lagged:
            if lin is None:
                if s.refresh or self.fallback.E is None or s.ab_here is None:
                    lin = self._refresh(s.plan, s.ab_here)
                else:
                    lin = self.fallback.corrected(s.ab_here)
            s.lin_exact, s.refresh = True, False
            s.lin_fresh = self.fallback.drift(s.plan) < self.options.step_tolerance  # J (to tolerance) here
        elif lin is None or (s.exact and not s.lin_exact):
            lin, s.lin_exact = self.linearize(s.plan, s.exact), s.exact
        s.lin = lin
        return lin

    def _advance(self, s: _Step, res: SolveResult, x: np.ndarray, lin_here: Linearization, more: bool) -> bool:
        """The step from the plan towards the QP's (line search), and the stall tests: whether
        the SQP has converged (``more``: iterations remain)."""
        new, s.lin, decreased = res.plan, None, True
        if self.options.line_search:
            # Trial points are linearised on this iteration's tangent (A, B, or the exact one
            # after a fallback), so the accepted one's serves the next iteration as it is.
            # Lagged: on A, B; the next iteration adds the correction (or re-evaluates J).
            on_exact = s.exact and self.options.exact_trials and not s.lagged
            new, s.lin, decreased = self._line_search(s.plan, res.plan, x, lin_here[2], on_exact, res.guess_cost)
            s.lin_exact = on_exact
        step = max(np.max(np.abs(new.X - s.plan.X)), np.max(np.abs(new.U - s.plan.U)))
        s.plan = new
        if s.exact and s.lagged:
            s.ab_here, s.lin = s.lin, None  # (None without a line search: evaluated afresh)
        if step < self.options.step_tolerance:
            if s.exact and s.lagged and self.options.certify and not s.lin_fresh and more:
                s.refresh = True  # converged on a lagged tangent: confirm on J at this plan
                s.last_step = np.inf
                return False
            return True
        stalls = not decreased or step > self.options.stall_ratio * s.last_step
        if s.exact and s.lagged and not s.lin_fresh and stalls:
            s.refresh = True  # the lagged tangent stalls: J at the new plan
        if self.linearizer.has_exact and not s.exact and stalls:
            s.exact = s.stalled = True  # stalled on A, B: finish this MPC step on the exact tangent
            self.fallback.stalled()
            if s.lagged:
                s.ab_here, s.lin, s.refresh = s.lin, None, True
        s.last_step = step
        return False

    def _end(self, s: _Step) -> None:
        """The step's end: the lagged correction kept for the next step, and the linearisation
        at the accepted plan carried to it."""
        fb = self.fallback
        if s.exact and s.lagged and s.lin is None:
            if fb.E is not None and s.ab_here is not None and not s.refresh:
                s.lin, s.lin_exact = fb.corrected(s.ab_here), True
            else:  # (a pending refresh: the next step starts on J)
                fb.E = fb.E_at = None
        if s.started_on_AB and not s.stalled:
            fb.settled()
        self._carry = (s.plan, s.lin, s.lin_exact, self.offset_free.d.copy())

    # ------------------------------------------------------------------------- merit, line search
    def merit(self, plan: Plan, x: np.ndarray, F: np.ndarray, cost: float | None = None) -> float:
        """cost + nu * L1 norm of the continuity gaps under the learned nonlinear dynamics
        (``F``: the learned xdot along the plan, from ``linearize``; ``cost``: the plan's cost if
        known)."""
        gaps = plan.X[:, 1:] - plan.X[:, :-1] - self.spec.dt * F
        cost = self.ocp.cost(plan, self.target()) if cost is None else cost
        return cost + self.nu_penalty * (np.abs(gaps).sum() + np.abs(plan.X[:, 0] - x).sum())

    def _line_search(
        self, plan: Plan, target: Plan, x: np.ndarray, F: np.ndarray, exact: bool = False, cost: float | None = None
    ) -> tuple[Plan, Linearization, bool]:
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
                None if target.S is None or plan.S is None else plan.S + t * (target.S - plan.S),
            )
            lin, cost = self._trial(cand, exact)
            if self.merit(cand, x, lin[2], cost) < m0:
                return cand, lin, True
            t *= 0.5
        return cand, lin, False
