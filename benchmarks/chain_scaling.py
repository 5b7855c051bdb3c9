"""Scaling with the state dimension: an N-link planar chain in PyBullet (state 2N, control N).

For N in {2, 4, 6, 8, 10}: collects random-torque data on ``snocp/ChainArm-v0``, trains a
control-affine structured model (fewer trajectories and epochs than the arm problem, stated
below), and runs seeded reaching episodes in one process in structured and autodiff mode,
printing step and solver times and their ratio. The problem is the arm's
(``problems/arm_reach.yaml``), with every per-joint entry repeated N times.

    python benchmarks/chain_scaling.py [--links 2 4 6 8 10] [--episodes 2] [--steps 30]
"""
from __future__ import annotations

import argparse
from dataclasses import replace

from snocp.config import load_problem
from snocp.solve import solve

try:
    from _table import print_mode_rows            # run as a script: benchmarks/ is on sys.path
except ImportError:  # pragma: no cover
    from benchmarks._table import print_mode_rows


def chain_problem(base, n: int, episodes: int, steps: int):
    tile = lambda pair: tuple(pair) * n  # noqa: E731  (per joint: angle, speed)
    env = replace(base.env, id="snocp/ChainArm-v0", kwargs={"n_links": n, "substeps": 5, "max_torque": 1.5,
                                                            "max_speed": 10.0, "max_angle": 3.0})
    data = replace(base.data, trajectories=200, max_steps=200, start_low=tile((-2.5, -2.0)), start_high=tile((2.5, 2.0)))
    train = replace(base.train, epochs=60)
    ocp = replace(base.ocp, Q=tile((10.0, 0.5)), Q_terminal=tile((100.0, 10.0)), R=(0.1,) * n,
                  x_lower=tile((-2.9, -8.0)), x_upper=tile((2.9, 8.0)), u_lower=(-1.5,) * n, u_upper=(1.5,) * n)
    angles = tuple(range(0, 2 * n, 2))
    task = replace(base.task, goal_state=(0.0,) * (2 * n), goal_indices=angles, angle_indices=angles)
    ev = replace(base.evaluation, episodes=episodes, steps=steps, start_low=tile((-1.0, -0.5)),
                 start_high=tile((1.0, 0.5)), goal_low=(-1.0,) * n, goal_high=(1.0,) * n,
                 success=replace(base.evaluation.success, tolerance=tile((0.05, 0.1))))
    return replace(base, name=f"chain_{n}", env=env, data=data, train=train, ocp=ocp, task=task, evaluation=ev)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="problems/arm_reach.yaml")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--links", type=int, nargs="+", default=[2, 4, 6, 8, 10])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    base = load_problem(args.problem)
    print("| links N | state 2N | mode | success | step ms median | step ms p90 | solver ms median | val loss | autodiff/structured |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in args.links:
        res = solve(chain_problem(base, n, args.episodes, args.steps), args.results_dir, progress=False, workers=1)
        print_mode_rows([n, 2 * n], res)


if __name__ == "__main__":
    main()
