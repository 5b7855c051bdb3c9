"""A problem's trained model under controller variants, on held-out episodes: the cost, horizon or
offset-free gain changed at evaluation only, the model (the file's, cached or built) the same for
every row.

A copy of the problem file with another ``ocp`` section would retrain from round 1 on (the
aggregation rounds are keyed by the controller that drove them); this runs the file's model as
it is. Each variant replaces the file's ``evaluation.seed`` by each of ``--seeds`` (keep them
away from the file's own evaluation seed and the rounds' seeds to stay held out) and runs the
structured mode (or ``--mode``) on those seeded episodes, the same in every row.

    python benchmarks/heldout.py [--problem problems/chain10_reach.yaml] [--seeds 2 3 4 5] [--episodes 20]
                                 [--variants base rates-x10 lqr ...] [--mode structured]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from snocp.problem import load_problem
from snocp.runs.pipeline import build
from snocp.runs.workers import evaluate

ROOT = Path(__file__).resolve().parents[1]


def _ocp(change):
    """A variant that changes the problem's ocp section."""
    return lambda p: replace(p, ocp=change(p.ocp))


def _rates(ocp, factor: float):
    """Q with the rate entries (odd indices: x = (angle, rate, angle, rate, ...)) scaled."""
    return replace(ocp, Q=tuple(q * (factor if i % 2 else 1.0) for i, q in enumerate(ocp.Q)))


def _graded(ocp, factor: float, rates: bool):
    """The rate (``rates``) or angle entries of Q (and, for angles, of a matrix-free Q_terminal)
    scaled by factor * k / mean(k), k the links outboard of the joint (N for the base, 1 for the
    tip): the inner joints, which move the most inertia, weighted more."""
    k = np.arange(len(ocp.R), 0, -1.0)
    scale = factor * k / k.mean()
    pick = (lambda i: i % 2 == 1) if rates else (lambda i: i % 2 == 0)
    graded = lambda W: tuple(float(w * (scale[i // 2] if pick(i) else 1.0)) for i, w in enumerate(W))
    out = replace(ocp, Q=graded(ocp.Q))
    if not rates and not isinstance(ocp.Q_terminal, str):
        out = replace(out, Q_terminal=graded(ocp.Q_terminal))
    return out


def _plan(ocp, iterations: int = 40):
    """``ocp.plan`` with the reachability weights (benchmarks/chain_oracle.py ``reach_plan``)."""
    from chain_oracle import reach_plan

    return reach_plan(ocp, iterations)


def _planned(ocp, **changes):
    """The reachability plan with some of its fields changed."""
    out = _plan(ocp)
    return replace(out, plan=replace(out.plan, **changes))


def _structured(**changes):
    """A variant that changes the problem's structured section."""
    return lambda p: replace(p, structured=replace(p.structured, **changes))


def _gain(gain: float):
    """The offset-free estimate's gain (structured.disturbance_gain)."""
    return _structured(disturbance_gain=gain)


def _rate_rows(p):
    """The offset-free estimate on the rate rows only (the odd state entries; the 10-link file until 0.17)."""
    return replace(p, structured=replace(p.structured, disturbance_indices=tuple(range(1, p.nx, 2))))


def _rate_bound(ocp, bound: float, weight: float):
    """Every joint rate bounded by +-bound in the OCP, softly (L1 weight), to keep the plan where the data is dense."""
    lo = tuple(-bound if i % 2 else v for i, v in enumerate(ocp.x_lower))
    hi = tuple(bound if i % 2 else v for i, v in enumerate(ocp.x_upper))
    return replace(ocp, x_lower=lo, x_upper=hi, soft_bound_weight=weight)


VARIANTS = {
    "base": lambda p: p,
    # the offset-free estimate and its target (0.18): on the rate rows only, without the target, or both as in 0.17
    "d-rates": _rate_rows,
    "no-target": _structured(target_control=False),
    "target": _structured(target_control=True),
    "d-all": _structured(disturbance_indices=None),
    "d-rates-no-target": lambda p: _structured(target_control=False)(_rate_rows(p)),
    "d-all-target": _structured(disturbance_indices=None, target_control=True),  # the 10-link file's, for another file
    "rate-bound-1.5": _ocp(lambda o: _rate_bound(o, 1.5, 100.0)),
    "rates-x5": _ocp(lambda o: _rates(o, 5.0)),
    "rates-x10": _ocp(lambda o: _rates(o, 10.0)),
    "rates-x20": _ocp(lambda o: _rates(o, 20.0)),
    "lqr": _ocp(lambda o: replace(o, Q_terminal="lqr")),
    "lqr-rates-x10": _ocp(lambda o: replace(_rates(o, 10.0), Q_terminal="lqr")),
    "horizon-40": _ocp(lambda o: replace(o, horizon=40)),
    "R-x10": _ocp(lambda o: replace(o, R=tuple(10.0 * np.array(o.R)))),
    "gain-0.15": _gain(0.15),
    "gain-0.6": _gain(0.6),
    "gain-0.9": _gain(0.9),
    "gain-0.6-rates-x10": lambda p: _gain(0.6)(_ocp(lambda o: _rates(o, 10.0))(p)),
    "horizon-60": _ocp(lambda o: replace(o, horizon=60)),
    "sqp-2": lambda p: replace(p, structured=replace(p.structured, sqp_iterations=2)),
    "rates-graded-x10": _ocp(lambda o: _graded(o, 10.0, rates=True)),
    "angles-graded": _ocp(lambda o: _graded(o, 1.0, rates=False)),
    # ocp.plan: the reachability plan (benchmarks/chain_oracle.py reach_plan), then tracked; the
    # variants change its length, its replanning or its stage weights
    "plan": _ocp(_plan),
    "plan-it10": _ocp(lambda o: _plan(o, 10)),
    "plan-steps-60": _ocp(lambda o: _planned(o, steps=60)),
    "plan-steps-70": _ocp(lambda o: _planned(o, steps=70)),
    "plan-steps-80": _ocp(lambda o: _planned(o, steps=80)),
    "replan-10": _ocp(lambda o: _planned(o, replan_every=10)),
    "replan-20": _ocp(lambda o: _planned(o, replan_every=20)),
    "plan-70-replan-20": _ocp(lambda o: _planned(o, steps=70, replan_every=20)),
    # the tracker's control cost on u - u_plan (``plan.track_controls``: the plan's controls fed forward)
    "plan-track-u": _ocp(lambda o: _planned(o, track_controls=True)),
    "plan-70-track-u": _ocp(lambda o: _planned(o, steps=70, track_controls=True)),
    "replan-10-track-u": _ocp(lambda o: _planned(o, replan_every=10, track_controls=True)),
    # the plan's stage weights: the file's rate entries (a slower plan), or Q x 0.01 with Q_terminal x 10
    "plan-70-slow": _ocp(lambda o: _planned(o, steps=70, Q=tuple(q if i % 2 else 1e-4 * q for i, q in enumerate(o.Q)))),
    "plan-70-mid": _ocp(
        lambda o: _planned(o, steps=70, Q=tuple(0.01 * np.array(o.Q)), Q_terminal=tuple(10.0 * np.array(o.Q_terminal)))
    ),
}


def held_out(problem, art, seeds: list[int], episodes: int, mode: str = "structured") -> tuple[list[int], list[float]]:
    """The successes per seed and every final error of ``episodes`` seeded episodes per seed."""
    counts, errors = [], []
    for seed in seeds:
        q = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=episodes))
        eps = evaluate(q, art, (mode,), episodes, workers=1, progress=False)[mode]
        counts.append(sum(e.success for e in eps))
        errors += [e.final_error for e in eps]
    return counts, errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "chain10_reach.yaml"))
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4, 5])
    ap.add_argument("--episodes", type=int, default=20, help="episodes per seed")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--mode", default="structured")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    if problem.evaluation.seed in args.seeds:
        raise SystemExit(f"--seeds: {problem.evaluation.seed} is {args.problem}'s evaluation.seed (not held out)")
    art = build(problem, args.results_dir)
    print(
        f"{args.problem}: model {art.model_info.get('hash')}, mode {args.mode}, "
        f"{args.episodes} episodes per seed, seeds {args.seeds}",
        flush=True,
    )
    print("| variant | " + " | ".join(f"seed {s}" for s in args.seeds) + " | all | success | final error median | s |")
    print("|---" * (len(args.seeds) + 5) + "|")
    for name in args.variants:
        t0 = time.monotonic()
        counts, errors = held_out(VARIANTS[name](problem), art, args.seeds, args.episodes, args.mode)
        total, n = sum(counts), args.episodes * len(args.seeds)
        print(
            f"| {name} | " + " | ".join(str(c) for c in counts) + f" | {total}/{n} | {total / n:.2f} | "
            f"{np.median(errors):.4f} | {time.monotonic() - t0:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
