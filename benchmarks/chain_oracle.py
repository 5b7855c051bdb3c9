"""The N-link chain's controller on the exact model: how much of the reaching task the MPC can do
at all, beside what it does on the learned model (issue 13: is the model or the controller the limit?).

``oracle`` is the problem's structured-section SQP (the same cost, horizon, real-time iteration,
QP solver and offset-free estimate) linearised on the chain's true equations
(``snocp.envs.chain_arm.casadi_step``: the env's substeps of PyBullet's semi-implicit Euler,
chained, with their Jacobians), so its predictions are the plant's to 1e-7. ``structured`` is the
problem's structured mode on its cached (or newly trained) model. Both run the same seeded
episodes: the evaluation's, with ``evaluation.seed`` replaced by each of ``--seeds``.

The substep is JIT-compiled when a C compiler is at hand (2.3 ms per horizon node at N = 10,
against 45 ms interpreted; ``--no-jit`` forces the interpreter).

    python benchmarks/chain_oracle.py [--problem problems/chain10_reach.yaml] [--seeds 1 2 3] [--episodes 10 20 20]
"""
from __future__ import annotations

import argparse
import shutil
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from snocp.api import Controller, make_mpc, ocp_spec
from snocp.config import load_problem
from snocp.envs.chain_arm import casadi_step
from snocp.evaluate import episode_setup, run_episode
from snocp.mpc import LTVController
from snocp.pipeline import build

ROOT = Path(__file__).resolve().parents[1]


def exact_tangent(problem, jit: bool) -> ca.Function:
    """(x, u) -> (f, df/dx, df/du) of the plant's one env step written as the OCP's Euler step:
    f = (x_next - x) / dt over the env's substeps, the substeps' Jacobians chained."""
    kw = problem.env.kwargs
    n, dt, substeps = int(kw["n_links"]), problem.env.dt, int(kw.get("substeps", 5))
    sub = casadi_step(n, dt, substeps, kw.get("joint_damping", 0.0))
    if jit:
        x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
        sub = ca.Function("chain_substep", [x, u], sub(x, u), {"jit": True, "compiler": "shell",
                                                              "jit_options": {"flags": ["-O1"]}})
    X, U = ca.MX.sym("x", 2 * n), ca.MX.sym("u", n)
    xk, Jx, Ju = X, ca.MX.eye(2 * n), ca.MX.zeros(2 * n, n)
    for _ in range(substeps):
        xk, a, b = sub(xk, U)
        Jx, Ju = a @ Jx, a @ Ju + b
    return ca.Function("f_tangent", [X, U], [(xk - X) / dt, (Jx - ca.MX.eye(2 * n)) / dt, Ju / dt],
                       ["x", "u"], ["f", "A", "B"])


def oracle_controller(problem, tangent: ca.Function) -> LTVController:
    st = problem.structured
    return LTVController(ocp_spec(problem), tangent, st.sqp_iterations, st.step_tolerance,
                         problem.model.state_offset, st.first_iterations, st.line_search, None, st.stall_ratio,
                         st.fallback_hold, st.qp_solver, st.qp_options, st.fallback_hold_max,
                         disturbance_gain=st.disturbance_gain, disturbance_indices=st.disturbance_indices)


def run(problem, mode: str, mpc) -> list:
    controller = Controller(problem, mpc, mode)
    return [run_episode(problem, controller, i, x0, goal, seed)
            for i, (x0, goal, seed) in enumerate(episode_setup(problem))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "chain10_reach.yaml"))
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--episodes", type=int, nargs="+", default=[10, 20, 20],
                    help="episodes per seed (one number: the same for every seed)")
    ap.add_argument("--horizon", type=int, default=None, help="override ocp.horizon (both modes)")
    ap.add_argument("--no-jit", action="store_true")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    if problem.env.id != "snocp/ChainArm-v0":
        raise SystemExit(f"{args.problem}: env.id: expected snocp/ChainArm-v0 (the chain's equations), "
                         f"got {problem.env.id}")
    episodes = args.episodes * len(args.seeds) if len(args.episodes) == 1 else args.episodes
    if len(episodes) != len(args.seeds):
        raise SystemExit(f"--episodes: expected one number or one per seed ({len(args.seeds)}), got {len(episodes)}")
    art = build(problem, args.results_dir)      # the file's model (its rounds are keyed by its controller)
    if args.horizon:                             # the controllers' horizon only
        problem = replace(problem, ocp=replace(problem.ocp, horizon=args.horizon))
    jit = not args.no_jit and shutil.which("gcc") is not None
    tangent = exact_tangent(problem, jit)
    print(f"{args.problem}: oracle (true equations, {'JIT' if jit else 'interpreted'}) and structured "
          f"(model {art.model_info.get('hash')}), horizon {problem.ocp.horizon}", flush=True)
    print("| seed | episodes | oracle success | structured success | oracle final error median | "
          "structured final error median | both fail | oracle s | structured s |")
    print("|---|---|---|---|---|---|---|---|---|")
    totals = np.zeros(3, dtype=int)
    for seed, n in zip(args.seeds, episodes):
        p = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=n))
        t0 = time.monotonic()
        oracle = run(p, "oracle", oracle_controller(p, tangent))
        t1 = time.monotonic()
        learned = run(p, "structured", make_mpc(p, art.export_dir, "structured", art.checkpoint))
        t2 = time.monotonic()
        so, sl = sum(e.success for e in oracle), sum(e.success for e in learned)
        both = sum(not a.success and not b.success for a, b in zip(oracle, learned))
        totals += (n, so, sl)
        print(f"| {seed} | {n} | {so}/{n} | {sl}/{n} | {np.median([e.final_error for e in oracle]):.4f} | "
              f"{np.median([e.final_error for e in learned]):.4f} | {both} | {t1 - t0:.0f} | {t2 - t1:.0f} |", flush=True)
    n, so, sl = totals
    print(f"all: oracle {so}/{n} = {so / n:.2f}, structured {sl}/{n} = {sl / n:.2f} "
          f"(structured / oracle {sl / max(so, 1):.2f})")


if __name__ == "__main__":
    main()
