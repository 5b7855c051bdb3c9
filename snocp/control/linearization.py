"""The SQP's passes of the dynamics along a plan: f_bar, A, B at its nodes.

A derivative source is a CasADi Function of one node, (x, u) -> (A, B), the structured model
(f = A (x - x_offset) + B u, the ``wrap_indices`` entries of x - x_offset wrapped to [-pi, pi)),
or (x, u) -> (f, df/dx, df/du), the exact tangent of any dynamics function. :class:`Linearizer`
evaluates it on the whole horizon at once (the mapped function, or a batched ``horizon`` pass:
``export.ab_horizon_function``, one pass per subnet), on two nodes (the ends of a shifted plan, a
point of the offset-free estimate), and at line-search trial points, where one call also gives the
plan's cost. Every per-step call goes through a function buffer (no DM conversion:
snocp.control.buffered). The optional ``exact`` tangent of the same model is the SQP's fallback
(snocp.control.fallback).

The passes return the model's own xdot; the offset-free estimate's d is added by the SQP.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from snocp.control.buffered import BufferedFunction
from snocp.control.ocp import Linearization, MultipleShootingOCP, Plan
from snocp.model.export import offset_error


class Linearizer:
    """f_bar, A, B of one derivative source (and optionally its exact tangent) along plans of
    ``ocp``'s horizon."""

    def __init__(
        self,
        ocp: MultipleShootingOCP,
        AB: ca.Function,
        exact: ca.Function | None = None,
        AB_horizon: ca.Function | None = None,
        exact_horizon: ca.Function | None = None,
        x_offset: np.ndarray | None = None,
        wrap_indices: tuple = (),
    ):
        spec = ocp.spec
        if AB.n_out() not in (2, 3):
            raise ValueError(f"SQPController: expected (x, u) -> (A, B) or (f, A, B), got {AB.n_out()} outputs")
        for name, fn, n_out in (("AB_horizon", AB_horizon, AB.n_out()), ("exact_horizon", exact_horizon, 3)):
            if fn is not None and (fn.n_out() != n_out or fn.size2_in(0) != spec.horizon):
                raise ValueError(
                    f"SQPController: {name} must give the {n_out} outputs of the per-node function "
                    f"on {spec.horizon} columns"
                )
        if exact_horizon is not None and exact is None:
            raise ValueError("SQPController: exact_horizon without exact")
        self.ocp, self.spec = ocp, spec
        self.tangent = AB.n_out() == 3  # (f, df/dx, df/du): f is an output, not A (x - x_o) + B u
        self.x_offset = np.zeros((spec.nx, 1)) if x_offset is None else np.asarray(x_offset, float).reshape(-1, 1)
        self.wrap_indices = tuple(wrap_indices)
        horizon_pass = AB.map(spec.horizon) if AB_horizon is None else AB_horizon
        self.AB_map = BufferedFunction(horizon_pass)
        self.AB_pair = BufferedFunction(AB.map(2))
        self._trial_fn = BufferedFunction(self._trial_function(horizon_pass, not self.tangent))
        self.exact_map: BufferedFunction | None = None
        self.exact_pair: BufferedFunction | None = None
        self._trial_exact_fn: BufferedFunction | None = None
        if exact is not None:
            exact_pass = exact.map(spec.horizon) if exact_horizon is None else exact_horizon
            self.exact_map, self.exact_pair = BufferedFunction(exact_pass), BufferedFunction(exact.map(2))
            self._trial_exact_fn = BufferedFunction(self._trial_function(exact_pass, False))
        self.exact_evaluations = 0  # horizon passes of the exact tangent (the fallback's cost)

    @property
    def has_exact(self) -> bool:
        return self.exact_map is not None

    def along(self, plan: Plan, exact: bool = False) -> Linearization:
        """f_bar, A, B along the plan's first N nodes, from one call on the whole horizon
        (``exact``: with the exact tangent function)."""
        X_bar, U_bar = plan.X[:, : self.spec.horizon], plan.U
        self.exact_evaluations += exact
        out = _call(self.exact_map if exact else self.AB_map, X_bar, U_bar)
        return self.assemble(out, X_bar, U_bar, exact)

    def pair(self, X2: np.ndarray, U2: np.ndarray, exact: bool = False) -> Linearization:
        """The same on two nodes (columns of X2, U2)."""
        return self.assemble(_call(self.exact_pair if exact else self.AB_pair, X2, U2), X2, U2, exact)

    def point(self, X2: np.ndarray, U2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f and B of the derivative source on two nodes (the offset-free estimate's ``PointModel``)."""
        _, _, F, _, B = self.pair(X2, U2)
        return F, B

    def assemble(self, out: list[np.ndarray], X_bar: np.ndarray, U_bar: np.ndarray, exact: bool) -> Linearization:
        nx, nu, N = self.spec.nx, self.spec.nu, X_bar.shape[1]
        A = out[-2].reshape((nx, N, nx)).transpose(1, 0, 2)  # (N, nx, nx)
        B = out[-1].reshape((nx, N, nu)).transpose(1, 0, 2)  # (N, nx, nu)
        if self.tangent or exact:
            F_bar = out[0].reshape((nx, N))
        else:
            dX = offset_error(X_bar, self.x_offset, self.wrap_indices)
            F_bar = np.einsum("kij,jk->ik", A, dX) + np.einsum("kij,jk->ik", B, U_bar)
        return X_bar, U_bar, F_bar, A, B

    def trial(self, plan: Plan, goal: np.ndarray, exact: bool) -> tuple[Linearization, float]:
        """(f_bar, A, B along the plan, the plan's cost towards ``goal``, the OCP's (nx + nu, N+1)
        parameter) from one call of the trial function."""
        args = [plan.X, plan.U, goal]
        if self.ocp.soft:
            args.append(plan.S if plan.S is not None else np.zeros((self.spec.nx, self.spec.horizon)))
        self.exact_evaluations += exact
        out = _call(self._trial_exact_fn if exact else self._trial_fn, *args)
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        A = out[1].reshape((nx, N, nx)).transpose(1, 0, 2)
        B = out[2].reshape((nx, N, nu)).transpose(1, 0, 2)
        F = out[0].reshape((nx, N))
        return (plan.X[:, :N], plan.U, F, A, B), float(out[3])

    def _trial_function(self, mapped: ca.Function, structured: bool) -> ca.Function:
        """One call per line-search trial point (X, U[, S], goal) -> (f, A, B along its first N
        nodes, its cost): the linearisation the next iteration needs and the merit's cost term,
        without a second call from Python (each costs ~40 us of overhead here)."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        X, U, goal = ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("goal", nx + nu, N + 1)
        ins = [X, U, goal] + ([ca.MX.sym("S", nx, N)] if self.ocp.soft else [])
        out = list(mapped(X[:, :N], U))
        if structured:  # f = A (x - x_o) + B u, node by node
            A_k, B_k = ca.MX.sym("A", nx, nx), ca.MX.sym("B", nx, nu)
            dx, u = ca.MX.sym("dx", nx), ca.MX.sym("u", nu)
            f = ca.Function("f", [A_k, B_k, dx, u], [ca.mtimes(A_k, dx) + ca.mtimes(B_k, u)]).map(N)
            out = [f(out[0], out[1], offset_error(X[:, :N], self.x_offset, self.wrap_indices), U), out[0], out[1]]
        cost = self.ocp.cost_function(*ins[:2], goal, *ins[3:])
        return ca.Function("trial", ins, out + [cost])


def _call(fn: BufferedFunction | None, *args: np.ndarray) -> list[np.ndarray]:
    """``fn(*args)``; the exact tangent's passes are asked for only where the SQP holds one."""
    if fn is None:
        raise RuntimeError("SQPController: an exact-tangent pass without the exact tangent")
    return fn(*args)
