"""Solver backends side by side: the SQP modes' LTV QPs in IPOPT and in HPIPM
(``structured.qp_solver``), and the nonlinear NLP in IPOPT and in fatrop (``ocp.solver``).

For each problem file, every row runs on the same seeded episodes in one process, one thread,
interleaved (episode 0 of every row, then episode 1, ...), so that a slow spell of a shared
machine falls on all rows alike; the step times compare as ratios within one run. Rows:

- ``structured`` and ``autodiff_sqp`` with ``qp_solver: ipopt`` and ``qp_solver: hpipm``
  (every other setting from the problem file, the exact-tangent fallback included);
- ``autodiff`` (the nonlinear NLP, exact derivatives) with ``ocp.solver: ipopt`` and ``fatrop``.

Printed per row: success, final error median, step time median / mean / p90 / p99 (the first step of an
episode, a cold start, included), QPs per step, the QP solver's share of the step (wall time of
the solver calls) and the rest (network passes, line search, Python), and the ratio of the
median step to ``structured`` with IPOPT QPs.

    python benchmarks/solvers.py problems/arm_reach.yaml [problems/cartpole_swingup.yaml ...] \\
        [--episodes 10] [--results-dir results]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

ROWS = (
    ("structured", "ipopt"),
    ("structured", "hpipm"),
    ("autodiff_sqp", "ipopt"),
    ("autodiff_sqp", "hpipm"),
    ("autodiff", "ipopt"),
    ("autodiff", "fatrop"),
)


def run(path: str, episodes: int, results_dir: str, variants: tuple = ROWS) -> list[dict]:
    import torch

    import snocp
    from snocp.control.factory import make_mpc
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup, run_episode
    from snocp.runs.pipeline import build

    torch.set_num_threads(1)
    problem = snocp.load_problem(path)
    artifacts = build(problem, results_dir, progress=False)
    ctrls = {}
    for mode, solver in variants:
        if mode == "autodiff":
            p, name = replace(problem, ocp=replace(problem.ocp, solver=solver)), f"{mode} ({solver} NLP)"
        else:
            p, name = (
                replace(problem, structured=replace(problem.structured, qp_solver=solver)),
                f"{mode} ({solver} QP)",
            )
        ctrls[name] = (p, Controller(p, make_mpc(p, artifacts.export_dir, mode, artifacts.checkpoint), mode, artifacts))
    eps = {name: [] for name in ctrls}
    setup = episode_setup(problem, episodes)
    for i, (x0, goal, seed) in enumerate(setup):
        for name, (p, ctrl) in ctrls.items():
            ep = run_episode(p, ctrl, i, x0, goal, seed)
            eps[name].append(ep)
            print(
                f"{problem.name} episode {i + 1}/{len(setup)} {name}: {'ok' if ep.success else 'FAIL'}",
                file=sys.stderr,
                flush=True,
            )
    rows = []
    for name, e_ in eps.items():
        rec = [r for e in e_ for r in e.records]
        step = np.array([r.step_time for r in rec]) * 1e3
        solver = np.array([r.solver_time for r in rec]) * 1e3
        rows.append(
            {
                "problem": problem.name,
                "row": name,
                "success": sum(bool(e.success) for e in e_),
                "episodes": len(e_),
                "error": float(np.median([e.final_error for e in e_])),
                "med": float(np.median(step)),
                "mean": float(np.mean(step)),
                "p90": float(np.percentile(step, 90)),
                "p99": float(np.percentile(step, 99)),
                "qps": float(np.mean([r.solves for r in rec])),
                "solver_med": float(np.median(solver)),
                "rest_med": float(np.median(step - solver)),
                "fallbacks": sum(bool(r.fallback) for r in rec),
            }
        )
    ref = rows[0]["med"]  # the first row asked for (structured, IPOPT QP by default)
    for r in rows:
        r["ratio"] = r["med"] / ref
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problems", nargs="*", default=["problems/arm_reach.yaml"])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--results-dir", default="results")
    ap.add_argument(
        "--rows",
        default=None,
        help="comma-separated subset of mode:solver rows, e.g. structured:ipopt,structured:hpipm "
        f"(default: all of {', '.join(m + ':' + s for m, s in ROWS)}); the first is the ratios' reference",
    )
    args = ap.parse_args(argv)
    rows_asked = ROWS
    if args.rows:
        rows_asked = tuple(tuple(r.split(":", 1)) for r in args.rows.split(","))
        bad = [":".join(r) for r in rows_asked if r not in ROWS]
        if bad:
            ap.error(f"--rows: unknown {', '.join(bad)} (expected some of {', '.join(m + ':' + s for m, s in ROWS)})")
    from snocp.runs.report import aligned

    t0 = time.perf_counter()
    rows = [r for path in args.problems for r in run(path, args.episodes, args.results_dir, rows_asked)]
    header = [
        "problem",
        "row",
        "success",
        "final error",
        "step ms median",
        "mean",
        "p90",
        "p99",
        "QPs/step",
        "solver ms median",
        "rest ms median",
        "failed solves",
        f"x {rows[0]['row']}",
    ]
    print(
        aligned(
            header,
            [
                [
                    r["problem"],
                    r["row"],
                    f"{r['success']}/{r['episodes']}",
                    f"{r['error']:.3g}",
                    f"{r['med']:.2f}",
                    f"{r['mean']:.2f}",
                    f"{r['p90']:.2f}",
                    f"{r['p99']:.2f}",
                    f"{r['qps']:.2f}",
                    f"{r['solver_med']:.2f}",
                    f"{r['rest_med']:.2f}",
                    str(r["fallbacks"]),
                    f"{r['ratio']:.2f}",
                ]
                for r in rows
            ],
        )
    )
    print(f"{args.episodes} episodes per problem, one thread, one process; wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
