"""The direct multiple-shooting NLP. CasADi only: it knows nothing of torch, envs or files.

    minimize    sum_{k<N} l(x_k, u_k, g_k) + m(x_N, g_N)        (snocp.problem.cost: quadratic tracking by default)
    subject to  x_0 = x_init,
                x_{k+1} = x_k + dt * xdot_k                        (explicit Euler, as the data's xdot)
                x_lower <= x_k <= x_upper  (k >= 1),  u_lower <= u_k <= u_upper

The goal g_k of node k is one goal for every node, or a reference (nx, N+1) that moves with the
node (``ocp.plan``: a plan of the whole episode, tracked).

The state bounds are hard, or soft when ``soft_bound_weight`` w > 0: slacks s_k >= 0 widen them
(x_lower - s_k <= x_k <= x_upper + s_k) at a cost w * sum(s_k), an exact penalty for w large
enough, so that a plant already past a bound still gives a feasible problem.

with ``xdot_k = f(x_k, u_k)`` (the nonlinear NLP) or, for the structured linear-time-varying
subproblem, ``xdot_k = f_bar_k + A_k (x_k - x_bar_k) + B_k (u_k - u_bar_k)`` with f_bar, A, B
evaluated along a reference plan (x_bar, u_bar) and passed in as parameters. The LTV problem is
a convex QP, re-linearised by the MPC along each new plan (an SQP whose constraint Jacobians
are the learned A and B).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TypeVar

import casadi as ca
import numpy as np

from snocp.problem import OCPConfig, StructuredConfig
from snocp.problem.cost import Cost, reference
from snocp.util import interrupts

# The LTV problem's parameters along a plan: X_bar (nx, N), U_bar (nu, N), F_bar (nx, N) (the
# dynamics' xdot at the plan's nodes), A (N, nx, nx), B (N, nx, nu).
Linearization = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

Sym = TypeVar("Sym", ca.MX, ca.SX)  # an expression of either CasADi symbol type


@dataclass(frozen=True)
class OCPSpec:
    nx: int
    nu: int
    horizon: int
    dt: float
    Q: tuple
    R: tuple
    Q_terminal: tuple | np.ndarray  # a diagonal, or the matrix of ocp.Q_terminal: lqr
    x_lower: tuple
    x_upper: tuple
    u_lower: tuple
    u_upper: tuple
    ipopt: dict = field(default_factory=dict)
    # LTV only: rho ||w - w_bar||^2 keeps each step near the linearisation
    proximal_weight: float = StructuredConfig.proximal_weight
    soft_bound_weight: float = OCPConfig.soft_bound_weight  # > 0: state bounds become soft with this L1 penalty
    cost: Cost | None = None  # None: quadratic tracking with Q, R, Q_terminal
    solver: str = OCPConfig.solver  # the nonlinear NLP's solver: "ipopt" or "fatrop" (stage-structured)
    fatrop: dict = field(default_factory=dict)  # fatrop's options (solver "fatrop")
    approach_steps: int = 0  # ocp.approach_time in steps: the reference's path to the goal (0: none)

    @property
    def objective(self) -> Cost:
        return self.cost if self.cost is not None else Cost.quadratic(self.Q, self.R, self.Q_terminal)

    def soft_bound_penalty(self, S: Sym) -> Sym:
        """w * sum(s): the L1 penalty of the state-bound slacks (the NLP's and the QP's)."""
        return self.soft_bound_weight * ca.sum1(ca.vec(S))

    def proximal_term(self, X: Sym, U: Sym, X_bar: Sym, U_bar: Sym) -> Sym:
        """rho ||w - w_bar||^2 over the nodes 0..N-1 and the controls: the LTV step kept near the
        linearisation point (the NLP's and the QP's)."""
        return self.proximal_weight * (ca.sumsqr(X[:, : self.horizon] - X_bar) + ca.sumsqr(U - U_bar))


@dataclass
class Plan:
    """A planned trajectory: states X (nx, N+1), controls U (nu, N) and the multipliers, an OCP's
    solution or its warm start (the episode planner's plan, of ``ocp.plan``, is one as well)."""

    X: np.ndarray
    U: np.ndarray
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None
    S: np.ndarray | None = None  # state-bound slacks (nx, N) when the bounds are soft


@dataclass
class SolveResult:
    plan: Plan
    status: str
    success: bool
    iterations: int
    solver_time: float  # IPOPT's own wall time, seconds
    cost: float
    max_violation: float
    guess_cost: float | None = None  # the objective at the guess, where a solver computes it anyway


class MultipleShootingOCP:
    """The NLP above for one dynamics function ``f`` (or its LTV form when ``f`` is None)."""

    def __init__(self, spec: OCPSpec, f: ca.Function | None = None):
        self.spec = spec
        self.linearized = f is None
        # Decision variables: states at every node, controls on every interval (fatrop: one
        # symbol per stage, so that the NLP can be laid out stage by stage, see _stagewise).
        self.fatrop = spec.solver == "fatrop" and not self.linearized
        self.soft = spec.soft_bound_weight > 0
        stages = self._stage_symbols() if self.fatrop else None
        if stages is not None:
            X, U = ca.horzcat(*stages[0]), ca.horzcat(*stages[1])
        else:
            X = ca.MX.sym("X", spec.nx, spec.horizon + 1)
            U = ca.MX.sym("U", spec.nu, spec.horizon)
        x_init = ca.MX.sym("x_init", spec.nx)
        # each node's goal and control reference (cost.reference)
        x_goal = ca.MX.sym("x_goal", spec.nx + spec.nu, spec.horizon + 1)
        params = [x_init, x_goal]
        xdot = self._dynamics(X, U, f, params)
        g, S = self._constrain(X, xdot, x_init, stages)
        objective = spec.objective
        cost = self._objective(objective, X, U, S, x_goal, params)

        # Solve with IPOPT.
        nx, nu, N = spec.nx, spec.nu, spec.horizon
        w = ca.vertcat(ca.vec(X), ca.vec(U), *([ca.vec(S)] if S is not None else []))
        # Per-node blocks of w and g (rows, nodes), in order, for shifting a plan by one node.
        self._w_blocks = [(nx, N + 1), (nu, N)] + ([(nx, N)] if self.soft else [])
        self._g_blocks = [(nx, N + 1)] + ([(nx, N), (nx, N)] if self.soft else [])
        nlp = {"x": w, "p": ca.vertcat(*[ca.vec(p) for p in params]), "f": cost, "g": g}
        if stages is not None:
            # Fatrop: the same NLP, stage by stage, its Riccati-based interior point.
            nlp, equality = self._stagewise(nlp, *stages, X, spec.dt * xdot)
            self.solver = ca.nlpsol("ocp", "fatrop", nlp, self._fatrop_options(equality))
            return
        self.solver = ca.nlpsol("ocp", "ipopt", nlp, self._ipopt_options(objective.quadratic_form))

    def _stage_symbols(self) -> tuple[list[ca.MX], list[ca.MX], list[ca.MX]]:
        """fatrop: one symbol per stage, states x_0..x_N, controls u_0..u_{N-1}, slacks s_1..s_N."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        xs = [ca.MX.sym(f"x_{k}", nx) for k in range(N + 1)]
        us = [ca.MX.sym(f"u_{k}", nu) for k in range(N)]
        ss = [ca.MX.sym(f"s_{k + 1}", nx) for k in range(N)] if self.soft else []
        return xs, us, ss

    def _dynamics(self, X: ca.MX, U: ca.MX, f: ca.Function | None, params: list[ca.MX]) -> ca.MX:
        """The state derivative on every interval, all nodes in one mapped call: ``f``, or (the
        LTV form, f None) f_bar + A (x - x_bar) + B (u - u_bar) of parameters added to ``params``."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        if f is not None:
            return f.map(N)(X[:, :N], U)
        X_bar, U_bar = ca.MX.sym("X_bar", nx, N), ca.MX.sym("U_bar", nu, N)
        F_bar = ca.MX.sym("F_bar", nx, N)
        A_all, B_all = ca.MX.sym("A", nx, nx * N), ca.MX.sym("B", nx, nu * N)
        params += [X_bar, U_bar, F_bar, A_all, B_all]
        dx, du = ca.MX.sym("dx", nx), ca.MX.sym("du", nu)
        A, B, fb = ca.MX.sym("A_k", nx, nx), ca.MX.sym("B_k", nx, nu), ca.MX.sym("f_k", nx)
        lin = ca.Function("f_lin", [dx, du, A, B, fb], [fb + ca.mtimes(A, dx) + ca.mtimes(B, du)])
        return lin.map(N)(X[:, :N] - X_bar, U - U_bar, A_all, B_all, F_bar)

    def _constrain(self, X: ca.MX, xdot: ca.MX, x_init: ca.MX, stages: tuple | None) -> tuple[ca.MX, ca.MX | None]:
        """The constraints g, their bounds ``lbg``, ``ubg`` and the variables' ``lbx``, ``ubx``;
        returns g and the slacks S (nx, N) of soft state bounds (None: hard bounds)."""
        spec = self.spec
        nx, N, dt = spec.nx, spec.horizon, spec.dt
        # Continuity constraints: the initial state, then one Euler gap per interval.
        gaps = X[:, 1:] - (X[:, :N] + dt * xdot)
        g = [X[:, 0] - x_init, ca.vec(gaps)]
        zeros = np.zeros(nx * (N + 1))
        lbg, ubg = [zeros], [zeros]

        # Bounds: node 0 is pinned by x_init, nodes 1..N lie in the state box (hard or soft).
        x_lo = np.tile(np.array(spec.x_lower, float), N)
        x_hi = np.tile(np.array(spec.x_upper, float), N)
        free = np.full(nx, np.inf)
        S = None
        if self.soft:
            S = ca.horzcat(*stages[2]) if stages is not None else ca.MX.sym("S", nx, N)
            g += [ca.vec(X[:, 1:] + S), ca.vec(X[:, 1:] - S)]
            lbg += [x_lo, np.full(nx * N, -np.inf)]
            ubg += [np.full(nx * N, np.inf), x_hi]
            x_lo, x_hi = np.full(nx * N, -np.inf), np.full(nx * N, np.inf)
        self.lbx = np.concatenate([-free, x_lo, np.tile(spec.u_lower, N)] + ([np.zeros(nx * N)] if self.soft else []))
        self.ubx = np.concatenate(
            [free, x_hi, np.tile(spec.u_upper, N)] + ([np.full(nx * N, np.inf)] if self.soft else [])
        )
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        return ca.vertcat(*g), S

    def _objective(
        self, objective: Cost, X: ca.MX, U: ca.MX, S: ca.MX | None, x_goal: ca.MX, params: list[ca.MX]
    ) -> ca.MX:
        """The stage and terminal cost (one cost object for every consumer), plus the soft-bound
        penalty and (LTV) the proximal term on the distance to the linearisation point."""
        spec = self.spec
        cost = objective.trajectory(X, U, x_goal)
        if S is not None:
            cost += spec.soft_bound_penalty(S)
        # The same objective as a function, for merit evaluations of plans in numpy.
        self.cost_function = ca.Function("J", [X, U, x_goal] + ([S] if S is not None else []), [cost])
        if self.linearized and spec.proximal_weight > 0:
            X_bar, U_bar = params[2], params[3]
            cost += spec.proximal_term(X, U, X_bar, U_bar)
        return cost

    def _fatrop_options(self, equality: list[bool]) -> dict:
        return {
            "structure_detection": "auto",
            "equality": equality,
            "print_time": False,
            "record_time": True,
            "error_on_fail": False,
            "fatrop": {"print_level": 0, **self.spec.fatrop},
        }

    def _ipopt_options(self, quadratic_cost: bool) -> dict:
        ipopt = {"print_level": 0, "sb": "yes", **self.spec.ipopt}
        if self.linearized:
            # A convex QP: constant derivatives, and Mehrotra's predictor-corrector, which IPOPT
            # recommends for convex QPs (with the default barrier update 15 of 900 cart-pole QPs
            # ended in a failed restoration, "Infeasible_Problem_Detected", though soft bounds
            # make every one of them feasible).
            # (A non-quadratic cost keeps IPOPT's Hessian updates; the constraints stay linear.)
            qp = {"hessian_constant": "yes", "mehrotra_algorithm": "yes"} if quadratic_cost else {}
            ipopt = {**qp, "jac_c_constant": "yes", "jac_d_constant": "yes", **ipopt}
        return {"ipopt": ipopt, "print_time": False, "record_time": True, "error_on_fail": False}

    def _stagewise(
        self, nlp: dict, xs: list[ca.MX], us: list[ca.MX], ss: list[ca.MX], X: ca.MX, step: ca.MX
    ) -> tuple[dict, list[bool]]:
        """The NLP reordered for fatrop: w = (x_0, u_0, s_1, x_1, u_1, s_2, ..., x_N) and, per
        stage k, the gap x_{k+1} - x_k - dt xdot_k, then the stage's other rows (x_0 = x_init at
        stage 0; with soft bounds the two bound rows of x_{k+1}, written through the dynamics
        as x_k + dt xdot_k +- s_{k+1}, since a row may only hold one stage's variables).

        ``self._w_perm`` / ``self._g_perm`` take the NLP layout (vec X, vec U, vec S; x_0 rows,
        gaps, soft rows) to the stage layout, so plans and multipliers stay in the NLP layout."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        ns = nx if self.soft else 0
        w: list[ca.MX] = []
        g: list[ca.MX] = []
        w_perm: list[int | np.integer] = []
        g_perm: list[int | np.integer] = []
        equality: list[bool] = []
        gaps = X[:, 1:] - X[:, :N] - step
        for k in range(N + 1):
            w += [xs[k]]
            w_perm += list(range(k * nx, (k + 1) * nx))
            if k == N:
                break
            w += [us[k]] + ([ss[k]] if self.soft else [])
            w_perm += list(nx * (N + 1) + k * nu + np.arange(nu))
            w_perm += list(nx * (N + 1) + nu * N + k * ns + np.arange(ns))
            g += [gaps[:, k]]
            g_perm += list(nx + k * nx + np.arange(nx))
            equality += [True] * nx
            if k == 0:
                g += [nlp["g"][:nx]]  # x_0 - x_init, as in the NLP
                g_perm += list(range(nx))
                equality += [True] * nx
            if self.soft:
                nxt = X[:, k] + step[:, k]
                g += [nxt + ss[k], nxt - ss[k]]
                g_perm += list(nx * (N + 1) + k * nx + np.arange(nx)) + list(
                    nx * (N + 1) + nx * N + k * nx + np.arange(nx)
                )
                equality += [False] * (2 * nx)
        self._w_perm, self._g_perm = np.array(w_perm), np.array(g_perm)
        self.lbx, self.ubx = self.lbx[self._w_perm], self.ubx[self._w_perm]
        self.lbg, self.ubg = self.lbg[self._g_perm], self.ubg[self._g_perm]
        return {"x": ca.vertcat(*w), "p": nlp["p"], "f": nlp["f"], "g": ca.vertcat(*g)}, equality

    def _to_stage_multipliers(self, lam_g: np.ndarray) -> np.ndarray:
        """NLP-layout multipliers -> fatrop's rows (its soft rows sit on x_{k+1} through the
        dynamics: its gap multiplier is the NLP's plus the soft rows')."""
        lam = lam_g.copy()
        if self.soft:
            nx, N = self.spec.nx, self.spec.horizon
            lam[nx : nx * (N + 1)] += lam[nx * (N + 1) : nx * (2 * N + 1)] + lam[nx * (2 * N + 1) :]
        return lam[self._g_perm]

    def _from_stage_multipliers(self, lam_stage: np.ndarray) -> np.ndarray:
        lam = np.empty_like(lam_stage)
        lam[self._g_perm] = lam_stage
        if self.soft:
            nx, N = self.spec.nx, self.spec.horizon
            lam[nx : nx * (N + 1)] -= lam[nx * (N + 1) : nx * (2 * N + 1)] + lam[nx * (2 * N + 1) :]
        return lam

    # ---------------------------------------------------------------------------------------------
    def initial_plan(self, x_init: np.ndarray) -> Plan:
        """Hold the initial state with zero control (clipped into the bounds)."""
        N = self.spec.horizon
        u0 = np.clip(np.zeros(self.spec.nu), self.spec.u_lower, self.spec.u_upper)
        return Plan(np.tile(np.asarray(x_init, float).reshape(-1, 1), (1, N + 1)), np.tile(u0.reshape(-1, 1), (1, N)))

    def solve(
        self, x_init: np.ndarray, x_goal: np.ndarray, guess: Plan, linearization: Linearization | None = None
    ) -> SolveResult:
        """Solve from ``guess`` (primal and, if present, dual warm start).

        ``linearization`` = (X_bar, U_bar, F_bar, A (N, nx, nx), B (N, nx, nu)) for the LTV problem.
        """
        nx, N = self.spec.nx, self.spec.horizon
        p = [np.asarray(x_init, float).ravel(), reference(x_goal, N, nx + self.spec.nu).ravel(order="F")]
        if self.linearized:
            if linearization is None:
                raise ValueError("MultipleShootingOCP.solve: the LTV problem needs its linearization")
            X_bar, U_bar, F_bar, A, B = linearization
            p += [
                X_bar.ravel(order="F"),
                U_bar.ravel(order="F"),
                F_bar.ravel(order="F"),
                np.concatenate(list(A), axis=1).ravel(order="F"),
                np.concatenate(list(B), axis=1).ravel(order="F"),
            ]
        parts = [guess.X.ravel(order="F"), guess.U.ravel(order="F")]
        if self.soft:
            parts.append(np.zeros(nx * N) if guess.S is None else guess.S.ravel(order="F"))
        w0 = np.concatenate(parts)
        args = {
            "x0": w0[self._w_perm] if self.fatrop else w0,
            "p": np.concatenate(p),
            "lbx": self.lbx,
            "ubx": self.ubx,
            "lbg": self.lbg,
            "ubg": self.ubg,
        }
        if guess.lam_g is not None and guess.lam_x is not None:
            args["lam_g0"], args["lam_x0"] = guess.lam_g, guess.lam_x
            if self.fatrop:
                args["lam_g0"], args["lam_x0"] = self._to_stage_multipliers(guess.lam_g), guess.lam_x[self._w_perm]
        with interrupts.solving():
            sol = self.solver(**args)
        stats = self.solver.stats()
        w, g = np.array(sol["x"]).ravel(), np.array(sol["g"]).ravel()
        lam_g, lam_x = np.array(sol["lam_g"]).ravel(), np.array(sol["lam_x"]).ravel()
        if self.fatrop:  # back to the NLP layout
            w, lam_x = self._unpermute(w, self._w_perm), self._unpermute(lam_x, self._w_perm)
            g, lam_g = self._unpermute(g, self._g_perm), self._from_stage_multipliers(lam_g)
        X, U, *S = self._split(w, self._w_blocks)
        g = g[: nx * (N + 1)]  # the continuity constraints
        plan = Plan(X, U, lam_g, lam_x, S[0] if S else None)
        status = stats.get("return_status", "unknown")
        if self.fatrop:  # fatrop returns a number; 0 is success
            status = "Solve_Succeeded" if status == 0 and stats.get("success", False) else f"Fatrop_Status_{status}"
        return SolveResult(
            plan=plan,
            status=str(status),
            success=bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", -1)),
            solver_time=float(stats.get("t_wall_total", np.nan)),
            cost=float(sol["f"]),
            max_violation=float(np.max(np.abs(g))) if g.size else 0.0,
        )

    def cost(self, plan: Plan, x_goal: np.ndarray) -> float:
        """The objective of ``plan`` (without the LTV proximal term)."""
        args = [plan.X, plan.U, reference(x_goal, self.spec.horizon, self.spec.nx + self.spec.nu)]
        if self.soft:
            args.append(plan.S if plan.S is not None else np.zeros((self.spec.nx, self.spec.horizon)))
        with interrupts.solving():
            return float(self.cost_function(*args))

    @staticmethod
    def _unpermute(v: np.ndarray, perm: np.ndarray) -> np.ndarray:
        out = np.empty_like(v)
        out[perm] = v
        return out

    @staticmethod
    def _split(v: np.ndarray, blocks: list) -> list[np.ndarray]:
        out, i = [], 0
        for rows, cols in blocks:
            out.append(v[i : i + rows * cols].reshape((rows, cols), order="F"))
            i += rows * cols
        return out

    def _shift_vector(self, v: np.ndarray, blocks: list) -> np.ndarray:
        """Every per-node block moved one node earlier, its last node repeated."""
        return np.concatenate([np.hstack([b[:, 1:], b[:, -1:]]).ravel(order="F") for b in self._split(v, blocks)])

    def shift(self, plan: Plan) -> Plan:
        """The plan one interval later: drop the first node, repeat the last (primal and dual)."""
        nx = self.spec.nx
        X = np.hstack([plan.X[:, 1:], plan.X[:, -1:]])
        U = np.hstack([plan.U[:, 1:], plan.U[:, -1:]])
        S = None if plan.S is None else np.hstack([plan.S[:, 1:], plan.S[:, -1:]])
        lam_g = lam_x = None
        if plan.lam_g is not None and plan.lam_x is not None:
            lam_g = self._shift_vector(plan.lam_g, self._g_blocks)
            lam_x = self._shift_vector(plan.lam_x, self._w_blocks)
            lam_x[:nx] = 0.0  # node 0 has no state bounds
        return Plan(X, U, lam_g, lam_x, S)
