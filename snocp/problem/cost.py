"""The one cost object: a stage cost l(x, u, goal) and a terminal cost m(x, goal) as CasADi
Functions, evaluated by the NLP, the SQP's merit function, the evaluation and MPPI alike.

    J = sum_{k<N} l(x_k, u_k, goal) + m(x_N, goal)

Built in (:meth:`Cost.quadratic`): tracking l = e' Q e + u' R u, m = e' Q_N e with e = x - goal
(Q_N diagonal, or a full matrix: with ``ocp.Q_terminal: lqr`` the LQR cost-to-go P of
:func:`lqr_terminal_weight`, so that a short horizon ends on what the rest of the way costs);
with ``angles`` the error of those entries is wrapped smoothly, e_i = 2 sin((x_i - goal_i) / 2),
so that a goal near +-pi costs the same from either side (e_i^2 = 2 (1 - cos(x_i - goal_i)), equal
to (x_i - goal_i)^2 to fourth order near the goal). User costs (:meth:`Cost.custom`): Python
functions of CasADi symbols ``stage(x, u, goal)`` and ``terminal(x, goal)`` returning scalars.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, overload

import casadi as ca
import numpy as np
import numpy.typing as npt

from snocp.util.user_code import load_object

if TYPE_CHECKING:  # (for the annotations only: the schema's package imports this module)
    from snocp.problem.schema import OCPConfig, TaskConfig


@dataclass(frozen=True)
class Cost:
    stage: ca.Function  # (x, u, goal) -> scalar
    terminal: ca.Function  # (x, goal) -> scalar
    quadratic_form: bool  # l, m quadratic in (x, u): the SQP's subproblem is then a QP
    name: str = "quadratic"
    weights: tuple | None = None  # the built-in quadratic's (Q, R, Q_terminal, angles); None: a user cost

    # -------------------------------------------------------------------------- constructors
    @classmethod
    def quadratic(
        cls, Q: Sequence[float], R: Sequence[float], Q_terminal: Sequence[float] | np.ndarray, angles: tuple = ()
    ) -> Cost:
        nx, nu = len(Q), len(R)
        x, u, g = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("goal", nx)
        e = x - g
        if angles:
            e = ca.vertcat(*[2 * ca.sin(e[i] / 2) if i in angles else e[i] for i in range(nx)])
        Qd, Rd, QN = ca.DM(Q), ca.DM(R), np.asarray(Q_terminal, dtype=float)
        stage = ca.Function("l", [x, u, g], [ca.dot(e * Qd, e) + ca.dot(u * Rd, u)], ["x", "u", "goal"], ["l"])
        m = ca.bilin(ca.DM(QN), e, e) if QN.ndim == 2 else ca.dot(e * ca.DM(QN), e)
        terminal = ca.Function("m", [x, g], [m], ["x", "goal"], ["m"])
        return cls(
            stage,
            terminal,
            quadratic_form=not angles,
            name="quadratic" + (" (wrapped angles)" if angles else ""),
            weights=(tuple(Q), tuple(R), tuple(map(tuple, QN)) if QN.ndim == 2 else tuple(QN), tuple(angles)),
        )

    @classmethod
    def custom(cls, nx: int, nu: int, stage: Callable, terminal: Callable | None = None, name: str = "custom") -> Cost:
        """A user's cost from functions of CasADi symbols; ``terminal`` None means m = 0."""
        x, u, g = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("goal", nx)
        l_expr = _scalar(stage(x, u, g), "stage cost")
        m_expr = _scalar(terminal(x, g), "terminal cost") if terminal is not None else ca.SX(0)
        quad = all(_is_quadratic(ex, ca.vertcat(x, u)) for ex in (l_expr, m_expr))
        return cls(
            ca.Function("l", [x, u, g], [l_expr], ["x", "u", "goal"], ["l"]),
            ca.Function("m", [x, g], [m_expr], ["x", "goal"], ["m"]),
            quad,
            name,
        )

    # -------------------------------------------------------------------------- torch
    def torch_terms(self) -> tuple[Callable, Callable] | None:
        """The built-in quadratic's stage (x, u, goal) -> l and terminal (x, goal) -> m as batched
        torch functions (rows of x, u; float64), the same formulas as the CasADi ones, for
        sampling MPC's rollouts; None for a user cost (it goes through CasADi)."""
        if self.weights is None:
            return None
        import torch  # torch only for MPPI: the other modes never load it

        Q_, R_, QN_, angles = self.weights
        nx = len(Q_)
        Q, R = (torch.tensor(np.asarray(v, dtype=float), dtype=torch.float64) for v in (Q_, R_))
        QN = torch.tensor(np.asarray(QN_, dtype=float), dtype=torch.float64)
        full = QN.ndim == 2
        mask = torch.tensor([i in angles for i in range(nx)])

        def err(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
            e = x - g
            return torch.where(mask, 2 * torch.sin(e / 2), e)

        def stage(x: torch.Tensor, u: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
            e = err(x, g)
            return (e * e * Q).sum(-1) + (u * u * R).sum(-1)

        def terminal(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
            e = err(x, g)
            return ((e @ QN) * e).sum(-1) if full else (e * e * QN).sum(-1)

        return stage, terminal

    # -------------------------------------------------------------------------- evaluation
    @overload
    def trajectory(self, X: ca.MX, U: ca.MX, goal: ca.MX) -> ca.MX: ...
    @overload
    def trajectory(self, X: ca.SX, U: ca.SX, goal: ca.SX) -> ca.SX: ...
    @overload
    def trajectory(self, X: np.ndarray, U: np.ndarray, goal: np.ndarray) -> float: ...
    def trajectory(self, X: Any, U: Any, goal: Any) -> ca.MX | ca.SX | float:
        """J of a trajectory: X (nx, N+1), U (nu, N), numbers or CasADi symbols. ``goal``: one goal
        (nx,) for every node, or a reference (nx, N+1), column k the goal of node k; a reference of
        nx + nu rows also gives each node's control reference u_ref, and the stage cost is then
        l(x_k, u_k - u_ref_k, goal_k) (tracking a plan's controls: e' Q e + (u - u_ref)' R (u - u_ref))."""
        nx, N = X.shape[0], U.shape[1]
        G = reference(goal, N)
        if G.shape[0] > nx:  # the control reference (``ocp.plan.track_controls``) below the goals
            U, G = U - G[nx:, :N], G[:nx, :]
        total = ca.sum2(self.stage.map(N)(X[:, :N], U, G[:, :N])) + self.terminal(X[:, N], G[:, N])
        return total if isinstance(total, (ca.MX, ca.SX)) else float(total)

    def stage_batch(self, X: np.ndarray, U: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """l at every row of X (S, nx), U (S, nu) (numpy in, numpy out)."""
        S = X.shape[0]
        return np.asarray(self.stage.map(S)(X.T, U.T, np.tile(np.reshape(goal, (-1, 1)), (1, S)))).ravel()

    def terminal_batch(self, X: np.ndarray, goal: np.ndarray) -> np.ndarray:
        S = X.shape[0]
        return np.asarray(self.terminal.map(S)(X.T, np.tile(np.reshape(goal, (-1, 1)), (1, S)))).ravel()


@overload
def reference(goal: ca.MX, N: int, rows: int | None = None) -> ca.MX: ...
@overload
def reference(goal: ca.SX, N: int, rows: int | None = None) -> ca.SX: ...
@overload
def reference(goal: npt.ArrayLike, N: int, rows: int | None = None) -> np.ndarray: ...
def reference(goal: Any, N: int, rows: int | None = None) -> ca.MX | ca.SX | np.ndarray:
    """The goal of each of the N+1 nodes, (nx, N+1): a goal (nx,) repeated, or a reference as it is.
    With ``rows`` (nx + nu: the OCPs' parameter), the rows that the goal does not give (the
    control reference) are zero."""
    if isinstance(goal, (ca.MX, ca.SX)):
        return goal if goal.shape[1] == N + 1 else ca.repmat(goal, 1, N + 1)
    g = np.asarray(goal, dtype=float)
    g = g if g.ndim == 2 and g.shape[1] == N + 1 else np.tile(g.reshape(-1, 1), (1, N + 1))
    if rows is not None and g.shape[0] < rows:
        g = np.vstack([g, np.zeros((rows - g.shape[0], N + 1))])
    return g


def lqr_terminal_weight(
    A: np.ndarray, B: np.ndarray, Q: npt.ArrayLike, R: npt.ArrayLike, tol: float = 1e-10, max_doublings: int = 60
) -> np.ndarray:
    """P of the discrete LQR of x+ = A x + B u with stage cost x' Q x + u' R u (Q, R diagonals or
    matrices, R > 0): the stabilizing solution of P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA, the
    cost-to-go of the unconstrained infinite-horizon problem. Solved by the structure-preserving
    doubling iteration (quadratic convergence; each doubling covers twice the horizon) and checked
    on the equation's residual: a pair (A, B) that cannot be stabilized raises ValueError."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    Q = np.diag(np.asarray(Q, float)) if np.ndim(Q) == 1 else np.asarray(Q, float)
    R = np.diag(np.asarray(R, float)) if np.ndim(R) == 1 else np.asarray(R, float)
    if np.min(np.linalg.eigvalsh(R)) <= 0:
        raise ValueError("the LQR terminal weight needs R > 0 (every entry of ocp.R positive)")
    try:
        with np.errstate(all="ignore"):
            P = _doubling(A, B @ np.linalg.solve(R, B.T), Q, tol, max_doublings)
            BtP = B.T @ P
            K = np.linalg.solve(R + BtP @ B, BtP @ A)
            residual = np.linalg.norm(Q + A.T @ P @ A - A.T @ P @ B @ K - P)
            ok = bool(
                residual <= 1e-6 * max(1.0, float(np.linalg.norm(P)))  # False for nan too
                and np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0
            )
    except np.linalg.LinAlgError:
        ok = False
    if not ok:
        raise ValueError(
            "the LQR terminal weight: the Riccati equation has no stabilizing solution "
            "(the model linearised at the goal cannot be stabilized)"
        )
    return P


def _doubling(A: np.ndarray, G: np.ndarray, H: np.ndarray, tol: float, max_doublings: int) -> np.ndarray:
    """The doubling iteration of the Riccati equation (G = B R^-1 B', H = Q); H converges to P."""
    n = A.shape[0]
    for _ in range(max_doublings):
        W = np.linalg.inv(np.eye(n) + G @ H)
        H_next = H + A.T @ H @ W @ A
        G, A = G + A @ W @ G @ A.T, A @ W @ A
        done = np.linalg.norm(H_next - H) <= tol * max(1.0, float(np.linalg.norm(H_next)))
        H = H_next
        if done or not np.all(np.isfinite(H)):
            break
    return (H + H.T) / 2


def _scalar(expr: Any, what: str) -> ca.SX:
    """A user function's value (an SX expression, or anything SX takes) as a 1 x 1 SX."""
    expr = ca.SX(expr) if not isinstance(expr, ca.SX) else expr
    if expr.shape != (1, 1):
        raise ValueError(f"{what}: expected a scalar expression, got shape {expr.shape}")
    return expr


def _is_quadratic(expr: ca.SX, w: ca.SX) -> bool:
    """Whether ``expr`` is at most quadratic in ``w`` (its Hessian does not depend on w)."""
    H = ca.hessian(expr, w)[0]
    return not ca.depends_on(H, w)


def from_config(
    ocp: OCPConfig, task: TaskConfig, nx: int, nu: int, base_dir: str = ".", terminal_weight: np.ndarray | None = None
) -> Cost:
    """The cost of a problem's ``ocp`` and ``task`` sections (user functions imported here).
    ``terminal_weight``: the matrix that ``ocp.Q_terminal: lqr`` stands for (``api.terminal_weight``)."""
    if ocp.stage_cost is None:
        if ocp.terminal_cost is not None:
            raise ValueError("ocp.terminal_cost: needs ocp.stage_cost (the built-in cost has its own terminal term)")
        Q_terminal: tuple | np.ndarray
        if isinstance(ocp.Q_terminal, str):
            if terminal_weight is None:
                raise ValueError("ocp.Q_terminal: lqr is computed from the trained model (factory.terminal_weight)")
            Q_terminal = terminal_weight
        else:
            Q_terminal = ocp.Q_terminal
        return Cost.quadratic(ocp.Q, ocp.R, Q_terminal, tuple(task.angle_indices) if ocp.wrap_angles else ())

    def get(ref: Any) -> Any:  # a callable, None, or "module:function" (the user's)
        return ref if callable(ref) or ref is None else load_object(ref, base_dir)

    name = ocp.stage_cost if isinstance(ocp.stage_cost, str) else getattr(ocp.stage_cost, "__name__", "custom")
    return Cost.custom(nx, nu, get(ocp.stage_cost), get(ocp.terminal_cost), name=name)
