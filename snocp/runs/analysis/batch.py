"""Batched CasADi evaluation: states and controls as (S, N), (S, M) arrays, and the Jacobians of a
CasADi (x, u) -> xdot at S points in one ``map`` call. Shared by the truth and the model's side."""

from __future__ import annotations

import casadi as ca
import numpy as np

from snocp.problem import Problem


def as_batch(problem: Problem, x, u) -> tuple[np.ndarray, np.ndarray, bool]:
    """(x (S, N), u (S, M), whether x was a single 1-D state), as float64."""
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    single = x.ndim == 1
    x = x.reshape(-1, problem.nx)
    u = u.reshape(-1, problem.nu)
    if len(x) != len(u):
        raise ValueError(f"x has {len(x)} states but u has {len(u)} controls")
    return x, u, single


def jacobian_function(f: ca.Function, nx: int, nu: int) -> ca.Function:
    """(x, u) -> (df/dx, df/du, f) of a CasADi (x, u) -> xdot."""
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    y = f(x, u)
    return ca.Function("jacobians", [x, u], [ca.jacobian(y, x), ca.jacobian(y, u), y])


def mapped(fn: ca.Function, x: np.ndarray, u: np.ndarray) -> list[np.ndarray]:
    """Every output of ``fn`` at the S columns (x_k, u_k), evaluated by ``fn.map(S)``, as (S, rows, cols)."""
    S = len(x)
    if S == 0:
        return [np.zeros((0, fn.size1_out(i), fn.size2_out(i))) for i in range(fn.n_out())]
    outs = fn.map(S)(x.T, u.T)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    # map() concatenates matrix outputs horizontally: block k is columns k*cols..(k+1)*cols.
    return [np.array(M).reshape(fn.size1_out(i), S, fn.size2_out(i)).transpose(1, 0, 2) for i, M in enumerate(outs)]
