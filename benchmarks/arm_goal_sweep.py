"""Arbitrary goals for the arm: ``snocp solve --goal`` across the joint range, as one table.

    python benchmarks/arm_goal_sweep.py [--results-dir results] [--episodes 3]

Each goal runs the problem's seeded random starts in both modes; prints a markdown table of
success rate and median final error per goal and mode.
"""
from __future__ import annotations

import argparse

from snocp.config import load_problem
from snocp.run import solve

GOALS = [(2.5, 2.5), (2.5, -2.5), (-2.5, 2.5), (-2.5, -2.5), (2.8, 0.0), (-2.8, 0.0), (0.0, 2.8), (0.0, -2.8)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="problems/arm_reach.yaml")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args()
    problem = load_problem(args.problem)
    print("| goal (theta1, theta2) | structured success | structured err med | autodiff success | autodiff err med |")
    print("|---|---|---|---|---|")
    for goal in GOALS:
        m = solve(problem, args.results_dir, goal=list(goal), episodes=args.episodes, progress=False)["modes"]
        s, a = m["structured"], m["autodiff"]
        print(f"| {goal} | {s['success_rate']:.2f} | {s['final_error']['median']:.3g} | "
              f"{a['success_rate']:.2f} | {a['final_error']['median']:.3g} |", flush=True)


if __name__ == "__main__":
    main()
