"""The SQP's horizon pass on a plant's true equations (the ``oracle_sqp`` mode): what the same
controller reaches with an exact model, beside what it reaches with the learned one.

At each node the pass gives the plant's own one-step map as xdot, f = (x_next - x) / dt (the
integrator and substeps of :meth:`snocp.plants.plant.Plant.dynamics`, so the OCP's Euler step
reproduces the plant exactly), and its tangent by the zero-order hold of the vector field's
Jacobian (Ac, Bc), the mean of its values at the step's start (x, u) and end (x_next, u)

    [Phi  Gamma]                 [Ac  Bc]
    [ 0     I  ]  =  expm( dt *  [ 0   0] ),   A = (Phi - I) / dt,   B = Gamma / dt,

the linearisation of the flow over dt with that Jacobian held over the step. Exact in f; A, B
against the one-step map's own Jacobian (relative error, median and worst of the states tried):
on the two-link arm, half its state box and random torques in the full box, A 3.6 % and 87 %
(from the start alone 12 % and 204 %, from the end alone 14 % and 325 %), B 1.8 % and 6 %; on the
10-link chain's closed loop A 0.9 % and 41 %, B 0.6 %. The exact tangent would cost far more:
differentiating the chain's 40 substeps through CasADi took 0.27 s a node. A stiff mode (the chain's light tip links:
eigenvalues near -900 1/s, dt 0.05 s) is damped in Phi as in the plant, where an Euler
linearisation I + dt Ac would blow it up.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

TAYLOR_TERMS = 12  # of expm's series after scaling to norm <= 1/2: error below 1e-16


def expm(M: np.ndarray) -> np.ndarray:
    """The matrix exponential of each (n, n) matrix of the batch M (K, n, n): scaling and
    squaring with a Taylor series."""
    norm = float(np.abs(M).sum(axis=-1).max()) if M.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    Ms = M / 2.0**s
    E = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    term = E.copy()
    for k in range(1, TAYLOR_TERMS + 1):
        term = term @ Ms / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _expanded(fn: ca.Function) -> ca.Function:
    """``fn`` as an SX Function where it expands (cheaper to evaluate and differentiate)."""
    try:
        return fn.expand()
    except RuntimeError:
        return fn


class TruePass:
    """(X (nx, K), U (nu, K)) -> [f (nx, K), A (nx, K nx), B (nx, K nu)] on the true equations: a
    horizon pass (``snocp.control.linearization.Pass``) of the SQP's exact-tangent layout."""

    def __init__(self, one_step: ca.Function, field: ca.Function, dt: float):
        self.dt = float(dt)
        self.nx, self.nu = one_step.size1_in(0), one_step.size1_in(1)
        self.one_step = one_step
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        field = _expanded(field)
        xdot = field(x, u)
        self.jacobian = ca.Function("field_jacobian", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
        self._maps: dict[int, tuple[ca.Function, ca.Function]] = {}

    def _mapped(self, K: int) -> tuple[ca.Function, ca.Function]:
        if K not in self._maps:
            self._maps[K] = (self.one_step.map(K), self.jacobian.map(K))
        return self._maps[K]

    def __call__(self, X: np.ndarray, U: np.ndarray) -> list[np.ndarray]:
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        nx, nu, K = self.nx, self.nu, X.shape[1]
        step, jac = self._mapped(K)
        F = np.asarray(step(X, U))
        Jx0, Ju0 = (np.asarray(J) for J in jac(X, U))
        Jx1, Ju1 = (np.asarray(J) for J in jac(X + self.dt * F, U))
        Jx, Ju = 0.5 * (Jx0 + Jx1), 0.5 * (Ju0 + Ju1)
        M = np.zeros((K, nx + nu, nx + nu))
        M[:, :nx, :nx] = Jx.reshape(nx, K, nx).transpose(1, 0, 2)
        M[:, :nx, nx:] = Ju.reshape(nx, K, nu).transpose(1, 0, 2)
        E = expm(self.dt * M)
        A = (E[:, :nx, :nx] - np.eye(nx)) / self.dt
        B = E[:, :nx, nx:] / self.dt
        return [F, A.transpose(1, 0, 2).reshape(nx, K * nx), B.transpose(1, 0, 2).reshape(nx, K * nu)]
