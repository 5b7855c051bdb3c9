"""Arbitrary goals for the arm: ``snocp solve --goal`` across the joint range, as one table.

    python benchmarks/arm_goal_sweep.py [--results-dir results] [--episodes 3] [--plan-steps 45 [--track-controls]]

Each goal runs the problem's seeded random starts in both modes; prints a markdown table of
success rate and median final error per goal and mode. ``--plan-steps N``: both modes plan each
episode first (``ocp.plan`` with the reachability weights of benchmarks/chain_oracle.py: Q x 1e-4,
Q_terminal x 100, R as it is, arriving at step N), then track the plan.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from snocp.problem import load_problem
from snocp.runs.solve import solve

GOALS = [(2.5, 2.5), (2.5, -2.5), (-2.5, 2.5), (-2.5, -2.5), (2.8, 0.0), (-2.8, 0.0), (0.0, 2.8), (0.0, -2.8)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="problems/arm_reach.yaml")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--plan-steps", type=int, default=None, help="plan, then track: the plan arrives at this step")
    ap.add_argument(
        "--track-controls",
        action="store_true",
        help="with --plan-steps: the tracker's control cost on u - u_plan (plan.track_controls)",
    )
    args = ap.parse_args()
    problem = load_problem(args.problem)
    if args.plan_steps:
        from chain_oracle import reach_plan

        plan = reach_plan(problem.ocp).plan
        problem = replace(
            problem,
            ocp=replace(problem.ocp, plan=replace(plan, steps=args.plan_steps, track_controls=args.track_controls)),
        )
    print("| goal (theta1, theta2) | structured success | structured err med | autodiff success | autodiff err med |")
    print("|---|---|---|---|---|")
    for goal in GOALS:
        m = solve(problem, args.results_dir, goal=list(goal), episodes=args.episodes, progress=False)["modes"]
        s, a = m["structured"], m["autodiff"]
        print(
            f"| {goal} | {s['success_rate']:.2f} | {s['final_error']['median']:.3g} | "
            f"{a['success_rate']:.2f} | {a['final_error']['median']:.3g} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
