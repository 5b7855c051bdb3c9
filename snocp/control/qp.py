"""The structured SQP's LTV QP for a structure-exploiting solver (HPIPM, through CasADi's conic).

The same QP as ``MultipleShootingOCP`` builds for IPOPT in its linearised form, with the
variables and constraints in the stage order a Riccati-based solver needs:

    w = (x_0, u_0, s_1,  x_1, u_1, s_2,  ...,  x_{N-1}, u_{N-1}, s_N,  x_N)

    x_{k+1} = Ad_k x_k + Bd_k u_k + c_k          (Ad = I + dt A_k, Bd = dt B_k,
                                                   c = dt (f_bar - A_k x_bar - B_k u_bar))
    x_0 = x_init (its bounds),  u_lower <= u_k <= u_upper,  x_lower <= x_k <= x_upper (k >= 1)

With soft state bounds (``soft_bound_weight`` w > 0) the bounds on x_{k+1} become two rows of
stage k written through the dynamics, with the slack s_{k+1} >= 0 riding as an extra control
of that stage (HPIPM's own soft constraints are not exposed by CasADi):

    x_lower <= Ad_k x_k + Bd_k u_k + c_k + s_{k+1},   Ad_k x_k + Bd_k u_k + c_k - s_{k+1} <= x_upper

The cost is the problem's cost object, expanded to second order at the guess (exact for the
quadratic tracking cost), plus w * sum(s) and the proximal term. The constraint data (the
nonzeros of Ad_k, Bd_k and the offsets c_k) is gathered in numpy from A, B (``AffineGather``); one
CasADi Function builds the cost's data and calls the solver, so a QP is one call from Python.
Its result is returned in the layout of the IPOPT NLP (``MultipleShootingOCP``: w = (vec X,
vec U, vec S), g = (x_0 rows, gaps, soft rows)), so plans, shifts, merits and warm starts are shared by both backends.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from snocp.control.buffered import BufferedFunction
from snocp.control.ocp import OCPSpec, Plan, SolveResult
from snocp.problem.cost import reference

HPIPM_STATUS = {
    0: "Solve_Succeeded",
    1: "Maximum_Iterations_Exceeded",
    2: "HPIPM_Min_Step_Length",
    3: "HPIPM_NaN_In_Computations",
}
# HPIPM's defaults for this QP: "speed" solved the arm's QP in 0.47 ms against 0.85 ms for
# "robust" at the same answer (docs/studies/solvers.md); ``warm_start`` 1 starts HPIPM from the primal guess
# (the shifted plan), which took a perturbed arm QP from 8 to 5 iterations; infinite bounds
# become +-inf, and HPIPM's 1e8 default stalled the soft QP at iter_max (see ``default_inf``).
HPIPM_DEFAULTS = {"mode": "speed", "iter_max": 50, "warm_start": 1}


def default_inf(spec: OCPSpec) -> float:
    """The number that stands for an infinite bound: 1e3, or 100 x the largest finite bound."""
    finite = [abs(v) for v in (*spec.x_lower, *spec.x_upper, *spec.u_lower, *spec.u_upper) if np.isfinite(v)]
    return max(1e3, 100.0 * max(finite, default=0.0))


class AffineGather:
    """``outputs``, SX expressions of the vector ``v`` each affine in at most one entry of it
    (out_i = a_i + b_i v_j), evaluated on numpy arrays as a gather: the QP's constraint data
    (A_qp's nonzeros dt A_k[i, j] (+1), dt B_k[i, j], -1; bounds -c_k[i] or constants)."""

    def __init__(self, v: ca.SX, outputs: ca.SX):
        out = ca.vec(outputs)
        J = ca.jacobian(out, v)
        if ca.depends_on(J, v):
            raise ValueError("AffineGather: the outputs are not affine in v")
        J_dm = ca.evalf(J)
        rows, cols = J_dm.sparsity().get_triplet()
        if len(set(rows)) != len(rows):
            raise ValueError("AffineGather: an output depends on more than one entry of v")
        self.size = out.numel()
        self.const = np.array(ca.evalf(ca.substitute(out, v, ca.DM.zeros(v.numel())))).ravel()
        self.rows = np.array(rows, dtype=int)
        self.cols = np.array(cols, dtype=int)
        self.coef = np.array(J_dm.nonzeros())

    def __call__(self, v: np.ndarray) -> np.ndarray:
        out = self.const.copy()
        out[self.rows] += self.coef * v[self.cols]
        return out


class StageQP:
    """The LTV QP of one ``OCPSpec`` solved by HPIPM; ``solve`` mirrors ``MultipleShootingOCP.solve``."""

    def __init__(self, spec: OCPSpec, options: dict | None = None):
        self.spec = spec
        nx, nu, N = spec.nx, spec.nu, spec.horizon
        self.soft = spec.soft_bound_weight > 0
        self.ns = nx if self.soft else 0
        self.nz = nx + nu + self.ns  # variables of stages 0..N-1
        self.n = N * self.nz + nx
        self._ix, self._iu, self._is = self._layout()

        # Symbols: the variables and the QP's parameters.
        w = ca.SX.sym("w", self.n)
        x_init, x_goal = ca.SX.sym("x_init", nx), ca.SX.sym("x_goal", nx + nu, N + 1)
        X_bar, U_bar = ca.SX.sym("X_bar", nx, N), ca.SX.sym("U_bar", nu, N)
        A_all, B_all = ca.SX.sym("A", nx, nx * N), ca.SX.sym("B", nx, nu * N)
        c_all = ca.SX.sym("c", nx, N)  # c_k, each stage's offset
        w_exp = ca.SX.sym("w_exp", self.n)  # the expansion point of the cost (the guess)
        X = ca.reshape(w[self._ix], nx, N + 1)
        U = ca.reshape(w[self._iu], nu, N)
        S = ca.reshape(w[self._is], self.ns, N) if self.soft else None

        # The constraint rows: A_qp w within bounds affine in c. Their data is gathered in numpy
        # (``AffineGather``): on the 10-link chain CasADi's evaluation of the same expressions took
        # about a fifth of the QP call.
        g, lba, uba = self._constraints(X, U, S, c_all, A_all, B_all)
        A_qp = ca.jacobian(g, w)  # linear in w: depends on A, B only
        g_0 = ca.substitute(g, w, ca.DM.zeros(self.n))  # g = A_qp w + g_0 (zero here)
        self.a_sparsity = A_qp.sparsity()
        self.a_nonzeros = AffineGather(ca.vertcat(ca.vec(A_all), ca.vec(B_all)), A_qp.get_nz(False, ca.Slice()))
        self.row_bounds = AffineGather(ca.vec(c_all), ca.vertcat(lba - g_0, uba - g_0))

        # Cost: second-order expansion at w_exp.
        J, plain = self._cost(w, X, U, S, x_goal, X_bar, U_bar)
        H, grad = ca.hessian(J, w)
        H = ca.substitute(H, w, w_exp)
        q = ca.substitute(grad, w, w_exp) - ca.mtimes(H, w_exp)
        lbx_e, ubx_e = self._variable_bounds(x_init)

        params = [x_init, x_goal, X_bar, U_bar, w_exp]
        data = ca.Function("qp_cost", params, [H, q, lbx_e, ubx_e])
        objective = ca.Function("J", [w, x_goal, X_bar, U_bar], [J])  # the true objective, as IPOPT reports it
        self.solver = ca.conic(
            "ltv_qp", "hpipm", {"h": H.sparsity(), "a": self.a_sparsity}, self._conic_options(options)
        )
        self.call = self._one_call(data, objective, plain)

    def _layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each NLP block lives in the stage-ordered w: vec X ((nx, N+1), order F), vec U,
        vec S (s_1..s_N)."""
        nx, nu, N, nz = self.spec.nx, self.spec.nu, self.spec.horizon, self.nz
        stage = np.arange(N)[:, None] * nz
        ix = np.concatenate([(stage + np.arange(nx)).ravel(), N * nz + np.arange(nx)])
        iu = (stage + nx + np.arange(nu)).ravel()
        is_ = (stage + nx + nu + np.arange(self.ns)).ravel()
        return ix, iu, is_

    def _constraints(
        self,
        X: ca.SX,
        U: ca.SX,
        S: ca.SX | None,
        c_all: ca.SX,
        A_all: ca.SX,
        B_all: ca.SX,
    ) -> tuple[ca.SX, ca.SX, ca.SX]:
        """The constraint rows g and their bounds, stage by stage: the dynamics gap, then (soft
        bounds) the two bound rows; c_all's column k is stage k's offset c_k."""
        spec = self.spec
        nx, nu, N, dt = spec.nx, spec.nu, spec.horizon, spec.dt
        rows: list[ca.SX] = []
        lba: list[ca.SX | ca.DM] = []
        uba: list[ca.SX | ca.DM] = []
        x_lo, x_hi = ca.DM(spec.x_lower), ca.DM(spec.x_upper)
        for k in range(N):
            A_k, B_k = A_all[:, k * nx : (k + 1) * nx], B_all[:, k * nu : (k + 1) * nu]
            c = c_all[:, k]
            nxt = X[:, k] + dt * (ca.mtimes(A_k, X[:, k]) + ca.mtimes(B_k, U[:, k]))  # Ad x_k + Bd u_k
            rows.append(nxt - X[:, k + 1])
            lba.append(-c)
            uba.append(-c)
            if S is not None:
                rows += [nxt + S[:, k], nxt - S[:, k]]
                lba += [x_lo - c, ca.DM.zeros(nx) - np.inf]
                uba += [ca.DM.zeros(nx) + np.inf, x_hi - c]
        return ca.vertcat(*rows), ca.vertcat(*lba), ca.vertcat(*uba)

    def _cost(
        self, w: ca.SX, X: ca.SX, U: ca.SX, S: ca.SX | None, x_goal: ca.SX, X_bar: ca.SX, U_bar: ca.SX
    ) -> tuple[ca.SX, ca.Function]:
        """The QP's objective J (the problem's cost, the soft-bound penalty and the proximal term)
        and the merit's cost, without the proximal term, as a function of (w, x_goal)."""
        spec = self.spec
        J = spec.objective.trajectory(X, U, x_goal)
        if S is not None:
            J += spec.soft_bound_penalty(S)
        plain = ca.Function("J_plain", [w, x_goal], [J])  # without the proximal term: the merit's cost
        if spec.proximal_weight > 0:
            J += spec.proximal_term(X, U, X_bar, U_bar)
        return J, plain

    def _variable_bounds(self, x_init: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Variable bounds: x_0 pinned, then the boxes (free states under soft bounds), slacks >= 0."""
        spec, n, nx, N = self.spec, self.n, self.spec.nx, self.spec.horizon
        lbx, ubx = np.zeros(n), np.zeros(n)
        lbx[self._iu], ubx[self._iu] = np.tile(spec.u_lower, N), np.tile(spec.u_upper, N)
        state_lo = np.full(nx * N, -np.inf) if self.soft else np.tile(spec.x_lower, N)
        state_hi = np.full(nx * N, np.inf) if self.soft else np.tile(spec.x_upper, N)
        lbx[self._ix[nx:]], ubx[self._ix[nx:]] = state_lo, state_hi
        lbx[self._is], ubx[self._is] = 0.0, np.inf
        pin = ca.SX.zeros(n)
        pin[self._ix[:nx]] = x_init
        mask = np.ones(n)
        mask[self._ix[:nx]] = 0.0
        return ca.DM(lbx) * mask + pin, ca.DM(ubx) * mask + pin

    def _conic_options(self, options: dict | None) -> dict:
        """CasADi's conic options for HPIPM: the stage dimensions, then ``options`` (``hpipm``:
        HPIPM's own, over :data:`HPIPM_DEFAULTS`; ``inf``: see :func:`default_inf`)."""
        nx, nu, N, ns = self.spec.nx, self.spec.nu, self.spec.horizon, self.ns
        opts = dict(options or {})
        hpipm = {**HPIPM_DEFAULTS, **opts.pop("hpipm", {})}
        return {
            "N": N,
            "nx": [nx] * (N + 1),
            "nu": [nu + ns] * N + [0],
            "ng": [2 * ns] * N + [0],
            "inf": opts.pop("inf", default_inf(self.spec)),
            "hpipm": hpipm,
            "error_on_fail": False,
            **opts,
        }

    def _one_call(self, data: ca.Function, objective: ca.Function, plain: ca.Function) -> BufferedFunction:
        """One call: the cost's data, then the solver on it and on the constraint data (A_qp's
        nonzeros and the row bounds, inputs; every output of the conic call kept in the MX graph)."""
        p_mx = [ca.MX.sym(data.name_in(i), data.sparsity_in(i)) for i in range(data.n_in())]
        a_nz = ca.MX.sym("a_nonzeros", self.a_sparsity.nnz())
        lba, uba = (ca.MX.sym(name, self.row_bounds.size // 2) for name in ("lba", "uba"))
        w0 = ca.MX.sym("w0", self.n)
        Hm, qm, lbxm, ubxm = data(*p_mx)
        Am = ca.MX(self.a_sparsity, a_nz)
        sol = self.solver(h=Hm, g=qm, a=Am, lba=lba, uba=uba, lbx=lbxm, ubx=ubxm, x0=w0)
        cost = objective(sol["x"], p_mx[1], p_mx[2], p_mx[3])
        guess_cost = plain(p_mx[-1], p_mx[1])  # at w_exp: where the line search starts
        return BufferedFunction(
            ca.Function(
                "ltv_qp_solve",
                [*p_mx, a_nz, lba, uba, w0],
                [sol["x"], cost, sol["lam_a"], sol["lam_x"], sol["cost"], guess_cost],
            )
        )

    # ---------------------------------------------------------------------------------------------
    def stage_vector(self, X: np.ndarray, U: np.ndarray, S: np.ndarray | None) -> np.ndarray:
        w = np.empty(self.n)
        w[self._ix], w[self._iu] = X.ravel(order="F"), U.ravel(order="F")
        if self.soft:
            w[self._is] = 0.0 if S is None else S.ravel(order="F")
        return w

    def solve(self, x_init: np.ndarray, x_goal: np.ndarray, guess: Plan, linearization: tuple) -> SolveResult:
        """The LTV QP at ``linearization`` = (X_bar, U_bar, F_bar, A (N, nx, nx), B (N, nx, nu)),
        from the primal guess (HPIPM takes no dual warm start)."""
        nx, nu, N = self.spec.nx, self.spec.nu, self.spec.horizon
        X_bar, U_bar, F_bar, A, B = linearization
        w_exp = self.stage_vector(guess.X, guess.U, guess.S)
        dt = self.spec.dt
        c = dt * (F_bar - np.einsum("kij,jk->ik", A, X_bar) - np.einsum("kij,jk->ik", B, U_bar))
        AB = np.concatenate([A.transpose(0, 2, 1).ravel(), B.transpose(0, 2, 1).ravel()])  # vec A_all, vec B_all
        bounds = self.row_bounds(c.ravel(order="F"))
        half = bounds.size // 2
        args = [
            np.asarray(x_init, float),
            reference(x_goal, N, nx + nu),
            X_bar,
            U_bar,
            w_exp,
            self.a_nonzeros(AB),
            bounds[:half],
            bounds[half:],
            w_exp,
        ]
        t0 = time.perf_counter()
        w, cost, lam_a, lam_xs, _, guess_cost = self.call(*args)
        wall = time.perf_counter() - t0
        stats = self.call.stats()  # the embedded solver's statistics
        X = w[self._ix].reshape((nx, N + 1), order="F")
        U = w[self._iu].reshape((nu, N), order="F")
        S = w[self._is].reshape((nx, N), order="F") if self.soft else None
        plan = Plan(X, U, *self._nlp_multipliers(lam_a, lam_xs), S)
        gaps = (
            X[:, 1:]
            - X[:, :-1]
            - np.einsum("kij,jk->ik", A, X[:, :-1] - X_bar) * self.spec.dt
            - np.einsum("kij,jk->ik", B, U - U_bar) * self.spec.dt
            - self.spec.dt * F_bar
        )
        code = int(stats.get("return_status", -1))
        return SolveResult(
            plan=plan,
            status=HPIPM_STATUS.get(code, f"HPIPM_Status_{code}"),
            success=code == 0,
            iterations=int(stats.get("iter_count", -1)),
            solver_time=wall,
            cost=float(cost),
            max_violation=float(np.max(np.abs(gaps))),
            guess_cost=float(guess_cost),
        )

    def _nlp_multipliers(self, lam_a: np.ndarray, lam_xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """HPIPM's multipliers in the IPOPT NLP's layout.

        The NLP's gap row is x_{k+1} - (Ad x_k + Bd u_k + c) (the negative of the QP's), and its
        soft rows are written on x_{k+1} rather than through the dynamics; equating the two
        Lagrangians gives lam_gap = -pi - (mu_lower + mu_upper), the soft rows' multipliers equal."""
        nx, N, ns = self.spec.nx, self.spec.horizon, self.ns
        per = lam_a.reshape(N, nx + 2 * ns)
        pi = per[:, :nx]
        lo, hi = per[:, nx : nx + ns], per[:, nx + ns :]
        gap = -pi - (lo + hi) if self.soft else -pi
        parts = [lam_xs[self._ix[:nx]], gap.ravel()]
        if self.soft:
            parts += [lo.ravel(), hi.ravel()]
        lam_x = np.concatenate([lam_xs[self._ix], lam_xs[self._iu], lam_xs[self._is]])
        lam_x[:nx] = 0.0  # node 0 is pinned by a constraint in the NLP, not a bound
        return np.concatenate(parts), lam_x
