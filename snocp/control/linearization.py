"""The SQP's passes of the dynamics along a plan: f_bar, A, B at its nodes.

A derivative source is a CasADi Function of one node, (x, u) -> (A, B), the structured model
(f = A (x - x_offset) + B u, the ``wrap_indices`` entries of x - x_offset wrapped to [-pi, pi)),
or (x, u) -> (f, df/dx, df/du), the exact tangent of any dynamics function. :class:`Linearizer`
evaluates it on the whole horizon at once, on two nodes (the ends of a shifted plan, a point of
the offset-free estimate), and at line-search trial points, where the pass also gives the plan's
cost. A horizon pass is the mapped function, a CasADi Function of the whole horizon
(``export.ab_horizon_function``: one pass per subnet), or a :data:`Pass` in numpy on any number
of nodes (``snocp.control.netpass.NetPass``: the same batched pass on numpy's BLAS, which the
factory uses where it has the network's weights). Every per-step CasADi call goes through a
function buffer (no DM conversion: snocp.control.buffered). The two-node passes remember the nodes they evaluated in an
episode (:class:`NodeCache`): a step's estimate and steady-state control ask for nodes that an
earlier pass already evaluated. The optional ``exact`` tangent of the same model is the SQP's
fallback (snocp.control.fallback).

The passes return the model's own xdot; the offset-free estimate's d is added by the SQP.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import casadi as ca
import numpy as np

from snocp.control.buffered import BufferedFunction
from snocp.control.ocp import Linearization, MultipleShootingOCP, Plan
from snocp.model.export import offset_error

# (X (nx, K), U (nu, K)) -> the outputs of the per-node function mapped over the K columns, as
# numpy arrays (A: nx x K nx, ...), for any K: snocp.control.netpass.NetPass.ab and .tangent
Pass = Callable[[np.ndarray, np.ndarray], list[np.ndarray]]
HorizonPass = ca.Function | Pass | None  # None: the per-node function mapped over the horizon


class NodeCache:
    """A per-node function ``fn`` on two nodes at a time (the outputs of ``fn.map(2)``) that
    remembers the last ``size`` nodes it evaluated and evaluates only the others: the mapped
    CasADi function (one node: ``fn`` itself, the same bits), or ``batch``, a :data:`Pass` of
    the same function, on one node at a time (the matrix-vector products of two single nodes
    took 0.12 ms on the 10-link chain, the matrix products of the pair 0.22 ms).

    A node is its x, and its u where ``fn``'s outputs depend on u: the structured A(x), B(x) of
    a control-affine model do not, so the steady-state control at the goal, the offset-free
    estimate at the last measured state and the shifted plan's first node share one evaluation
    (on the 10-link chain the two-node passes were 4 of a step's 8 ms, docs/performance.md).
    ``clear`` at an episode's start: an episode's values do not depend on the episodes before it."""

    def __init__(self, fn: ca.Function, batch: Pass | None = None, size: int = 8):
        self.one: Pass = batch if batch is not None else BufferedFunction(fn)
        self.two: Pass = batch if batch is not None else BufferedFunction(fn.map(2))
        self.alone = batch is not None  # numpy: one node at a time (matrix-vector products: faster)
        self.uses_u = any(fn.which_depends(fn.name_in(1), fn.name_out(), 1, False))
        self.widths = [fn.size2_out(i) for i in range(fn.n_out())]  # columns of each output per node
        self.size = size
        self.nodes: OrderedDict[bytes, list[np.ndarray]] = OrderedDict()  # key -> each output's block

    def clear(self) -> None:
        self.nodes.clear()

    def _key(self, x: np.ndarray, u: np.ndarray) -> bytes:
        return x.tobytes() + u.tobytes() if self.uses_u else x.tobytes()

    def __call__(self, X2: np.ndarray, U2: np.ndarray) -> list[np.ndarray]:
        """The outputs of ``fn.map(2)`` at the columns of X2, U2, as 2-D arrays."""
        X2, U2 = np.asarray(X2, dtype=float), np.asarray(U2, dtype=float)
        cols = [(np.ascontiguousarray(X2[:, k]), np.ascontiguousarray(U2[:, k])) for k in range(2)]
        keys = [self._key(x, u) for x, u in cols]
        missing = [k for k in range(2) if keys[k] not in self.nodes and keys[k] not in keys[:k]]
        if len(missing) == 2 and not self.alone:
            out = self.two(X2, U2)
            self._keep(keys[0], [o[:, :w] for o, w in zip(out, self.widths)])
            self._keep(keys[1], [o[:, w:] for o, w in zip(out, self.widths)])
        else:
            for k in missing:
                x, u = cols[k]
                out = self.one(x.reshape(-1, 1), u.reshape(-1, 1))
                self._keep(keys[k], [np.reshape(o, (-1, w)) for o, w in zip(out, self.widths)])
        for key in keys:
            self.nodes.move_to_end(key)
        blocks = [self.nodes[key] for key in keys]
        return [np.hstack([blocks[0][i], blocks[1][i]]) for i in range(len(self.widths))]

    def _keep(self, key: bytes, blocks: list[np.ndarray]) -> None:
        self.nodes[key] = blocks
        while len(self.nodes) > self.size:
            self.nodes.popitem(last=False)


class _Source:
    """One derivative source's three passes: the horizon, two nodes, a trial point."""

    def __init__(self, lin: Linearizer, fn: ca.Function, horizon: HorizonPass, structured: bool):
        self.batch: Pass | None = None
        self.horizon: Pass
        self.trial: Callable[..., list]
        if horizon is None or isinstance(horizon, ca.Function):
            mapped = fn.map(lin.spec.horizon) if horizon is None else horizon
            self.horizon = BufferedFunction(mapped)
            self.trial = BufferedFunction(lin._trial_function(mapped, structured))  # one call per trial point
        else:
            self.batch = self.horizon = horizon
            self.trial = lambda *args: lin._trial_batched(horizon, structured, *args)
        self.pair = NodeCache(fn, self.batch)


class Linearizer:
    """f_bar, A, B of one derivative source (and optionally its exact tangent) along plans of
    ``ocp``'s horizon."""

    def __init__(
        self,
        ocp: MultipleShootingOCP,
        AB: ca.Function,
        exact: ca.Function | None = None,
        AB_horizon: HorizonPass = None,
        exact_horizon: HorizonPass = None,
        x_offset: np.ndarray | None = None,
        wrap_indices: tuple = (),
    ):
        spec = ocp.spec
        if AB.n_out() not in (2, 3):
            raise ValueError(f"SQPController: expected (x, u) -> (A, B) or (f, A, B), got {AB.n_out()} outputs")
        for name, fn, n_out in (("AB_horizon", AB_horizon, AB.n_out()), ("exact_horizon", exact_horizon, 3)):
            if isinstance(fn, ca.Function) and (fn.n_out() != n_out or fn.size2_in(0) != spec.horizon):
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
        self._cost = BufferedFunction(ocp.cost_function)
        self.source = _Source(self, AB, AB_horizon, not self.tangent)
        self.exact_source = _Source(self, exact, exact_horizon, False) if exact is not None else None
        self.exact_evaluations = 0  # horizon passes of the exact tangent (the fallback's cost)

    @property
    def has_exact(self) -> bool:
        return self.exact_source is not None

    def reset(self) -> None:
        """An episode's start: the two-node passes forget their nodes."""
        for source in (self.source, self.exact_source):
            if source is not None:
                source.pair.clear()

    def _of(self, exact: bool) -> _Source:
        if not exact:
            return self.source
        if self.exact_source is None:
            raise RuntimeError("SQPController: an exact-tangent pass without the exact tangent")
        return self.exact_source

    def along(self, plan: Plan, exact: bool = False) -> Linearization:
        """f_bar, A, B along the plan's first N nodes, from one call on the whole horizon
        (``exact``: with the exact tangent function)."""
        X_bar, U_bar = plan.X[:, : self.spec.horizon], plan.U
        source = self._of(exact)
        self.exact_evaluations += exact
        return self.assemble(source.horizon(X_bar, U_bar), X_bar, U_bar, exact)

    def pair(self, X2: np.ndarray, U2: np.ndarray, exact: bool = False) -> Linearization:
        """The same on two nodes (columns of X2, U2)."""
        return self.assemble(self._of(exact).pair(X2, U2), X2, U2, exact)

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
            F_bar = self._structured_f(A, B, X_bar, U_bar)
        return X_bar, U_bar, F_bar, A, B

    def _structured_f(self, A: np.ndarray, B: np.ndarray, X_bar: np.ndarray, U_bar: np.ndarray) -> np.ndarray:
        """f = A (x - x_o) + B u at every node (A: (N, nx, nx), B: (N, nx, nu))."""
        dX = offset_error(X_bar, self.x_offset, self.wrap_indices)
        return np.einsum("kij,jk->ik", A, dX) + np.einsum("kij,jk->ik", B, U_bar)

    def trial(self, plan: Plan, goal: np.ndarray, exact: bool) -> tuple[Linearization, float]:
        """(f_bar, A, B along the plan, the plan's cost towards ``goal``, the OCP's (nx + nu, N+1)
        parameter) from one call of the trial function."""
        args = [plan.X, plan.U, goal]
        if self.ocp.soft:
            args.append(plan.S if plan.S is not None else np.zeros((self.spec.nx, self.spec.horizon)))
        source = self._of(exact)
        self.exact_evaluations += exact
        out = source.trial(*args)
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

    def _trial_batched(self, horizon: Pass, structured: bool, X: np.ndarray, U: np.ndarray, *rest: np.ndarray) -> list:
        """The trial function's outputs from a numpy horizon pass and one call of the cost."""
        N = self.spec.horizon
        out = horizon(X[:, :N], U)
        if structured:
            _, _, F, _, _ = self.assemble(out, X[:, :N], U, False)
            out = [F, *out]
        return [*out, self._cost(X, U, *rest)[0]]
