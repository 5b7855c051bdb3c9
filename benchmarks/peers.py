"""Peers on the same learned model and the same OCP: do-mpc and mpc.pytorch beside snocp's modes.

One process, one thread, the problem's seeded episodes (``snocp.runs.episode.episode_setup``), every
row on every episode, interleaved (episode 1: row 1, 2, ...; episode 2: ...), so a slow spell of a
shared machine falls on all rows alike. Success and final error are judged by
``snocp.runs.episode.run_episode``, exactly as ``snocp solve`` judges them; the step time is the wall
time of the controller call.

The OCP of every row: horizon ``ocp.horizon``, explicit Euler x + dt f(x, u) at ``env.dt``, the
cost sum_k (x_k - g)' Q (x_k - g) + u_k' R u_k + (x_N - g)' Q_N (x_N - g), state bounds on nodes
1..N, input bounds on every control. Rows:

- snocp ``structured``, ``autodiff_sqp``, ``autodiff`` (``snocp.control.factory.make_mpc``);
- do-mpc 5.1.2: a discrete-time model x+ = x + dt F(x, u) with F the exported
  ``dynamics_autodiff.casadi``, ``lterm``/``mterm`` the cost above, ``rterm`` zero, bounds on x
  (nodes 1..N-1 by do-mpc's ``bounds``, node N by its ``terminal_bounds``, which do-mpc leaves
  unbounded unless set) and u; IPOPT as do-mpc configures it (its defaults), and again with the
  problem's ``ocp.ipopt`` options; do-mpc's own warm start (the previous solution and
  multipliers, not shifted). The model's symbols are MX, so that F stays one call per node as in
  snocp's NLP; a third row uses do-mpc's default SX symbols, which inline the network;
- mpc.pytorch 0.0.6 box-DDP on the torch model, Jacobians by autograd
  (``GradMethods.AUTO_DIFF``: one backward pass per state row and node), and the same DDP with
  the Jacobians of all nodes from one vectorised ``torch.func`` call (``GradMethods.ANALYTIC``);
  T = N + 1 stages (x_0..x_N; the last stage weighs x_N with Q_N, its control moves nothing and
  is weighted by R, so it is zero), ``lqr_iter`` 10 as in mpc.pytorch's receding-horizon example
  (examples/gym_pendulum.py), warm start by its previous controls shifted one step. Box-DDP bounds
  the controls only: it has no state bounds.

    python benchmarks/peers.py problems/arm_reach.yaml [--episodes 10] [--results-dir results]

The peers are optional (``pip install do-mpc==5.1.2 && pip install --no-deps mpc==0.0.6``;
mpc 0.0.6 pins numpy<2 but runs on numpy 2); a missing one is skipped with one line.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

INSTALL = "pip install do-mpc==5.1.2 && pip install --no-deps mpc==0.0.6"
SNOCP_MODES = ("structured", "autodiff_sqp", "autodiff")
LQR_ITER = 10


# ------------------------------------------------------------------------------- peer controllers
class _PeerController:
    """The controller protocol of ``snocp.control.mpc.MPCController``: reset(goal), __call__(x) -> u,
    records, consecutive_failures. Subclasses implement ``_solve(x) -> (u, status, ok, iters,
    solver_time)``."""

    def __init__(self, problem):
        self.problem = problem
        self.nx, self.nu = problem.nx, problem.nu
        self.u_lower = np.array(problem.ocp.u_lower, float)
        self.u_upper = np.array(problem.ocp.u_upper, float)
        self.goal = np.zeros(self.nx)
        self.records: list = []
        self.consecutive_failures = 0

    def reset(self, goal: np.ndarray) -> None:
        self.goal = np.asarray(goal, float).reshape(self.nx)
        self.records = []
        self.consecutive_failures = 0
        self._reset()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        from snocp.control.mpc import StepRecord

        t0 = time.perf_counter()
        x = np.asarray(x, float).reshape(self.nx)
        u, status, ok, iters, solver_time = self._solve(x)
        u = np.asarray(u, float).reshape(self.nu)
        ok = ok and bool(np.all(np.isfinite(u)))
        if not np.all(np.isfinite(u)):
            u = np.zeros(self.nu)
        u = np.clip(u, self.u_lower, self.u_upper)
        self.consecutive_failures = 0 if ok else self.consecutive_failures + 1
        self.records.append(
            StepRecord(
                x=x.copy(),
                u=u.copy(),
                step_time=time.perf_counter() - t0,
                solver_time=solver_time,
                iterations=iters,
                status=status,
                fallback=not ok,
                solves=1,
            )
        )
        return u

    def _reset(self) -> None:
        raise NotImplementedError

    def _solve(self, x):
        raise NotImplementedError


class DoMPCController(_PeerController):
    """do-mpc 5.1.2 on the exported CasADi dynamics, the goal as a time-varying parameter."""

    USABLE = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded")

    def __init__(self, problem, F, ipopt: dict | None = None, symvar: str = "SX"):
        import do_mpc

        super().__init__(problem)
        o, nx, nu, dt = problem.ocp, self.nx, self.nu, problem.env.dt
        # SX (do-mpc's default): F is inlined into the expression graph; MX: F stays one call per node.
        model = do_mpc.model.Model("discrete", symvar_type=symvar)
        x = model.set_variable("_x", "x", (nx, 1))
        u = model.set_variable("_u", "u", (nu, 1))
        g = model.set_variable("_tvp", "goal", (nx, 1))
        model.set_rhs("x", x + dt * F(x, u))
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = o.horizon
        mpc.settings.t_step = dt
        mpc.settings.store_full_solution = False
        mpc.settings.supress_ipopt_output()
        if ipopt:
            mpc.settings.nlpsol_opts.update({f"ipopt.{k}": v for k, v in ipopt.items()})
        e = x - g
        Q, R, QN = (np.array(v, float) for v in (o.Q, o.R, o.Q_terminal))
        lterm = sum(Q[i] * e[i] ** 2 for i in range(nx)) + sum(R[j] * u[j] ** 2 for j in range(nu))
        mterm = sum(QN[i] * e[i] ** 2 for i in range(nx))
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(u=0.0)  # no input-change penalty (snocp has none)
        xl, xu = np.array(o.x_lower, float), np.array(o.x_upper, float)
        mpc.bounds["lower", "_x", "x"] = xl  # nodes 1..N-1
        mpc.bounds["upper", "_x", "x"] = xu
        mpc.terminal_bounds["lower", "x"] = xl  # node N (unbounded unless set)
        mpc.terminal_bounds["upper", "x"] = xu
        mpc.bounds["lower", "_u", "u"] = self.u_lower
        mpc.bounds["upper", "_u", "u"] = self.u_upper
        self._tvp = mpc.get_tvp_template()
        mpc.set_tvp_fun(lambda t: self._tvp)
        mpc.setup()
        self.mpc, self._first = mpc, True

    def _reset(self) -> None:
        for k in range(self.problem.ocp.horizon + 1):
            self._tvp["_tvp", k, "goal"] = self.goal
        self._first = True

    def _solve(self, x):
        mpc = self.mpc
        if self._first:
            # A fresh episode: do-mpc's own initial guess (x0 at every node, u0 = 0), no multipliers.
            mpc.x0 = x
            mpc.u0 = np.zeros(self.nu)
            mpc.set_initial_guess()
            mpc.flags["initial_run"] = False
            self._first = False
        u = mpc.make_step(x.reshape(-1, 1))
        st = mpc.solver_stats
        status = str(st.get("return_status", "unknown"))
        return (u, status, status in self.USABLE, int(st.get("iter_count", 0)), float(st.get("t_wall_total", np.nan)))


class MPCPytorchController(_PeerController):
    """mpc.pytorch 0.0.6 box-DDP on the torch model; ``vectorised``: the Jacobians of all nodes
    from one ``torch.func`` call (``GradMethods.ANALYTIC``) instead of its per-row autograd loop."""

    def __init__(self, problem, model, vectorised: bool = False, lqr_iter: int = LQR_ITER):
        import torch
        from mpc import mpc as mpc_mod

        # mpc 0.0.6 calls torch.lu / lu_solve, deprecated in torch 2: one warning each, not ours.
        warnings.filterwarnings("ignore", message=r"torch\.(lu|lu_solve) is deprecated", category=UserWarning)
        super().__init__(problem)
        o, nu, dt, N = problem.ocp, self.nu, problem.env.dt, problem.ocp.horizon
        self.torch, self.mpc_mod, self.T, self.lqr_iter, self.vectorised = torch, mpc_mod, N + 1, lqr_iter, vectorised

        def step(x, u):
            return x + dt * model(x, u)

        class Euler(torch.nn.Module):
            def forward(self, x, u):
                return step(x, u)

            def grad_input(self, x, u):
                jac = torch.func.vmap(torch.func.jacrev(step, argnums=(0, 1)))
                R, S = jac(x.detach(), u.detach())
                return R, S

        self.dyn = Euler()
        dtype = torch.float64
        stage = torch.diag(torch.tensor([*o.Q, *o.R], dtype=dtype))
        last = torch.diag(torch.tensor([*o.Q_terminal, *o.R], dtype=dtype))
        # 0.5 tau' C tau + c' tau with C = 2 diag(Q, R): the same cost as snocp's (not half of it).
        self.C = (2 * torch.stack([stage] * N + [last])).unsqueeze(1)  # (T, 1, nx+nu, nx+nu)
        self.u_lo = torch.tensor(self.u_lower, dtype=dtype).expand(self.T, 1, nu).clone()
        self.u_hi = torch.tensor(self.u_upper, dtype=dtype).expand(self.T, 1, nu).clone()
        self.cost = None
        self.u_init = None

    def _reset(self) -> None:
        torch = self.torch
        tau_goal = torch.cat(
            [torch.as_tensor(self.goal, dtype=torch.float64), torch.zeros(self.nu, dtype=torch.float64)]
        )
        c = -(self.C @ tau_goal)  # (T, 1, nx+nu)
        self.cost = self.mpc_mod.QuadCost(self.C, c)
        self.u_init = None  # zeros: its default

    def _solve(self, x):
        torch, M = self.torch, self.mpc_mod
        grad = M.GradMethods.ANALYTIC if self.vectorised else M.GradMethods.AUTO_DIFF
        ctrl = M.MPC(
            self.nx,
            self.nu,
            self.T,
            u_lower=self.u_lo,
            u_upper=self.u_hi,
            lqr_iter=self.lqr_iter,
            u_init=self.u_init,
            grad_method=grad,
            n_batch=1,
            backprop=False,
            exit_unconverged=False,
            verbose=-1,
        )
        x_t = torch.as_tensor(x, dtype=torch.float64).reshape(1, self.nx)
        _, U, _ = ctrl(x_t, self.cost, self.dyn)
        U = U.detach()
        self.u_init = torch.cat([U[1:], U[-1:]], dim=0)  # shifted warm start
        return U[0, 0].numpy(), "box-DDP", True, 0, 0.0


# ------------------------------------------------------------------------------- rows
def _check_ocp(problem) -> list[str]:
    """What in the problem the peers cannot take (they get the quadratic cost and hard bounds)."""
    o = problem.ocp
    if o.stage_cost is not None or o.terminal_cost is not None:
        raise SystemExit(f"{problem.path}: ocp.stage_cost: the peers take the quadratic cost (Q, R, Q_terminal) only")
    if isinstance(o.Q_terminal, str):
        raise SystemExit(
            f"{problem.path}: ocp.Q_terminal: the peers take a diagonal terminal weight, got {o.Q_terminal}"
        )
    notes = []
    if o.wrap_angles:
        notes.append("snocp wraps angle errors (ocp.wrap_angles), the peers do not")
    if o.soft_bound_weight > 0:
        notes.append(f"snocp's state bounds are soft (weight {o.soft_bound_weight:g}), the peers' hard")
    return notes


def build_rows(problem, artifacts) -> list[tuple[str, object, str]]:
    """(name, controller with the protocol, notes) for every row that can run here."""
    import casadi as ca

    from snocp.control.factory import make_mpc

    rows, missing = [], []
    qp = problem.structured.qp_solver
    for mode in SNOCP_MODES:
        note = {
            "structured": f"snocp's OCP: the reference (SQP, QPs in {qp}, as the problem file sets)",
            "autodiff_sqp": f"the same SQP on the exact Jacobian (QPs in {qp})",
            "autodiff": "IPOPT on the NLP, exact derivatives",
        }[mode]
        rows.append((f"snocp {mode}", make_mpc(problem, artifacts.export_dir, mode, artifacts.checkpoint), note))
    if qp != "ipopt":
        p = replace(problem, structured=replace(problem.structured, qp_solver="ipopt"))
        rows.insert(
            1,
            (
                "snocp structured (ipopt QP)",
                make_mpc(p, artifacts.export_dir, "structured", artifacts.checkpoint),
                "the same SQP with its QPs in IPOPT (structured.qp_solver: ipopt)",
            ),
        )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import do_mpc  # noqa: F401
    except ImportError:
        missing.append("do-mpc")
    else:
        F = ca.Function.load(str(Path(artifacts.export_dir) / "dynamics_autodiff.casadi"))
        base = "same OCP; terminal bounds set; rterm 0; warm start: do-mpc's own (previous solution, unshifted)"
        defaults = "IPOPT defaults as do-mpc leaves them (tol 1e-8, mu_init 0.1, max_iter 3000)"
        options = "IPOPT with ocp.ipopt, as snocp's autodiff"
        rows.append(
            (
                "do-mpc (its IPOPT defaults)",
                DoMPCController(problem, F, None, "MX"),
                f"{base}; MX model (F one call per node, as in snocp); {defaults}",
            )
        )
        rows.append(
            (
                "do-mpc (problem's IPOPT options)",
                DoMPCController(problem, F, dict(problem.ocp.ipopt), "MX"),
                f"{base}; MX model; {options}",
            )
        )
        rows.append(
            (
                "do-mpc (SX model, problem's IPOPT)",
                DoMPCController(problem, F, dict(problem.ocp.ipopt), "SX"),
                f"{base}; do-mpc's default SX model: F inlined into the graph; {options}",
            )
        )
    try:
        import mpc  # noqa: F401
    except ImportError:
        missing.append("mpc.pytorch")
    else:
        from snocp.model.train import build_model

        model = build_model(artifacts.checkpoint)
        base = (
            f"NO state bounds (box-DDP bounds u only); T = N+1 stages; lqr_iter {LQR_ITER}; "
            "warm start: previous u shifted"
        )
        rows.append(("mpc.pytorch box-DDP (autograd)", MPCPytorchController(problem, model), base))
        rows.append(
            (
                "mpc.pytorch box-DDP (vectorised jac)",
                MPCPytorchController(problem, model, vectorised=True),
                base + "; Jacobians by torch.func.vmap(jacrev) via GradMethods.ANALYTIC",
            )
        )
    if missing:
        print(f"peers: {' and '.join(missing)} not installed, skipping their rows: {INSTALL}", file=sys.stderr)
    return rows


# ------------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem", nargs="?", default="problems/arm_reach.yaml")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--results-dir", default="results")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    import snocp
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup, run_episode
    from snocp.runs.pipeline import build
    from snocp.runs.report import aligned, mode_metrics
    from snocp.util.artifacts import write_text

    wall0 = time.perf_counter()
    problem = snocp.load_problem(args.problem)
    if problem.plant is None:
        raise SystemExit(f"{problem.path}: env.id: the peers run the plant, and the problem names none")
    extra_notes = _check_ocp(problem)
    artifacts = build(problem, args.results_dir)
    rows = build_rows(problem, artifacts)
    ctrls = [(name, Controller(problem, c, name), note) for name, c, note in rows]
    setup = episode_setup(problem, args.episodes)
    episodes: dict[str, list] = {name: [] for name, _, _ in ctrls}
    for i, (x0, g, seed) in enumerate(setup):
        for name, ctrl, _ in ctrls:
            ep = run_episode(problem, ctrl, i, x0, g, seed)
            episodes[name].append(ep)
            ms = np.median([r.step_time for r in ep.records]) * 1e3
            print(
                f"episode {i + 1}/{len(setup)} {name}: {'ok' if ep.success else 'FAIL'}, final error "
                f"{ep.final_error:.3g}, step ms median {ms:.2f}",
                file=sys.stderr,
                flush=True,
            )

    stats = {name: mode_metrics(eps) for name, eps in episodes.items()}
    from snocp.control.mpc import USABLE_STATUSES as USABLE

    ref = stats["snocp structured"]["step_time_ms"]["median"]
    header = ["row", "success", "final error median", "step ms median", "step ms p90", "x structured", "notes"]
    table = []
    for name, _, note in ctrls:
        s = stats[name]
        n_ok = int(round(s["success_rate"] * s["episodes"]))
        lo, hi = np.array(problem.ocp.x_lower, float), np.array(problem.ocp.x_upper, float)
        outside = sum(int(np.sum(np.any((e.X[1:] < lo) | (e.X[1:] > hi), axis=1))) for e in episodes[name])
        if outside:
            note += f"; {outside} closed-loop states outside the state box"
        if s["fallback_steps"]:
            note += (
                f"; {s['fallback_steps']} failed solves ({', '.join(k for k in s['solver_status'] if k not in USABLE)})"
            )
        table.append(
            [
                name,
                f"{n_ok}/{s['episodes']}",
                f"{s['final_error']['median']:.3g}",
                f"{s['step_time_ms']['median']:.2f}",
                f"{s['step_time_ms']['p90']:.2f}",
                f"{s['step_time_ms']['median'] / ref:.2f}",
                note,
            ]
        )
    wall = time.perf_counter() - wall0
    command = "python benchmarks/peers.py " + " ".join(sys.argv[1:])
    print(aligned(header[:-1], [r[:-1] for r in table]))
    print("notes (where the OCP or the setup differs from snocp structured's):")
    for r in table:
        print(f"  {r[0]}: {r[-1]}")
    for n in extra_notes:
        print(f"note: {n}")
    print(
        f"{problem.name}, {args.episodes} episodes, horizon {problem.ocp.horizon}, one thread, one process; "
        f"wall time {wall:.0f} s"
    )

    out = Path(args.results_dir) / "benchmarks"
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "row",
            "successes",
            "episodes",
            "final_error_median",
            "step_ms_median",
            "step_ms_p90",
            "step_ms_p99",
            "ratio_to_structured",
            "fallback_steps",
            "notes",
        ]
    )
    for (name, _, _), cells in zip(ctrls, table):
        s = stats[name]
        w.writerow(
            [
                name,
                int(round(s["success_rate"] * s["episodes"])),
                s["episodes"],
                f"{s['final_error']['median']:.6g}",
                f"{s['step_time_ms']['median']:.4f}",
                f"{s['step_time_ms']['p90']:.4f}",
                f"{s['step_time_ms']['p99']:.4f}",
                f"{s['step_time_ms']['median'] / ref:.4f}",
                s["fallback_steps"],
                cells[-1],
            ]
        )
    write_text(out / "peers.csv", buf.getvalue())
    md = [
        f"`{command}` ({problem.name}, {args.episodes} episodes, horizon {problem.ocp.horizon}, one thread, "
        f"one process, wall time {wall:.0f} s)",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    md += ["| " + " | ".join(r) + " |" for r in table]
    md += [""] + [f"Note: {n}" for n in extra_notes]
    write_text(out / "peers.md", "\n".join(md).rstrip() + "\n")
    print(f"wrote {out / 'peers.csv'} and {out / 'peers.md'}")


if __name__ == "__main__":
    main()
