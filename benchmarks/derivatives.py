"""Derivative cost: f alone vs f with structured, autodiff and finite-difference Jacobians.

For the exported model of a problem, times one call (a single (x, u)) and one horizon (the
function mapped over N shooting nodes, as the OCP calls it), each as the median of repeated
batches, all in one process, and prints the ratio of each to f alone. Two more horizon rows are
the batched passes the SQP controllers use since 0.4 (``export.ab_horizon_function`` for A, B and
``export.tangent_horizon_function`` for the exact tangent: one pass of each subnet for all
nodes). Every call goes through a function buffer (``snocp.control.buffered``), as the controllers call
them, so no numpy-to-DM conversion is timed. The batches of all
variants are interleaved (variant 1, 2, ..., 1, 2, ...), so a slow spell of a shared machine
falls on every variant alike instead of on one.

    python benchmarks/derivatives.py problems/arm_reach.yaml [--results-dir results] [--repeats 15]
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from snocp.control.buffered import BufferedFunction
from snocp.model import export
from snocp.problem import load_problem
from snocp.runs.pipeline import build


def with_jacobians(f: ca.Function) -> ca.Function:
    x, u = ca.MX.sym("x", f.size1_in(0)), ca.MX.sym("u", f.size1_in(1))
    y = f(x, u)
    return ca.Function("fj", [x, u], [y, ca.jacobian(y, x), ca.jacobian(y, u)])


def time_batch(fn: ca.Function, args: list, number: int) -> float:
    t0 = time.perf_counter()
    for _ in range(number):
        fn(*args)
    return (time.perf_counter() - t0) / number


def interleaved_medians(calls: dict, repeats: int, number: int) -> dict:
    """Median seconds per call of each (fn, args) in ``calls``, batches interleaved."""
    samples = {k: [] for k in calls}
    for fn, a in calls.values():
        fn(*a)  # warm up
    for _ in range(repeats):
        for k, (fn, a) in calls.items():
            samples[k].append(time_batch(fn, a, number))
    return {k: float(np.median(v)) for k, v in samples.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("problem")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    problem = load_problem(args.problem)
    art = build(problem, args.results_dir)
    load = lambda m: export.load_function(art.export_dir / export.FUNCTION_FILES[m])  # noqa: E731
    f = load("autodiff")
    AB = load("AB")
    variants = {
        "f alone": f,
        "AB alone (the structured Jacobian)": AB,
        "f + structured Jacobian": with_jacobians(load("structured")),
        "f + autodiff Jacobian": with_jacobians(f),
        "f + finite-difference Jacobian": with_jacobians(load("fd")),
    }
    N = problem.ocp.horizon
    rng = np.random.default_rng(0)
    x1, u1 = rng.uniform(-1, 1, problem.nx), rng.uniform(-1, 1, problem.nu)
    xN, uN = rng.uniform(-1, 1, (problem.nx, N)), rng.uniform(-1, 1, (problem.nu, N))
    print(
        f"{problem.name}: N={problem.nx}, M={problem.nu}, hidden={list(problem.model.hidden)}, horizon={N}; "
        f"median of {args.repeats} batches"
    )
    print(f"{'variant':>36}  {'per call us':>11}  {'ratio':>6}  {'per horizon us':>14}  {'ratio':>6}")
    net = export.weights_from_checkpoint(art.checkpoint)
    batched = {
        "AB, batched horizon pass": export.ab_horizon_function(net, N),
        "f + autodiff Jacobian, batched": export.tangent_horizon_function(net, N),
    }
    one = interleaved_medians({k: (BufferedFunction(fn), [x1, u1]) for k, fn in variants.items()}, args.repeats, 1000)
    hor = interleaved_medians(
        {
            **{k: (BufferedFunction(fn.map(N)), [xN, uN]) for k, fn in variants.items()},
            **{k: (BufferedFunction(fn), [xN, uN]) for k, fn in batched.items()},
        },
        args.repeats,
        100,
    )
    base = (one["f alone"], hor["f alone"])
    for name in list(variants) + list(batched):
        per_call = f"{one[name] * 1e6:11.2f}  {one[name] / base[0]:6.2f}" if name in one else f"{'-':>11}  {'-':>6}"
        print(f"{name:>36}  {per_call}  {hor[name] * 1e6:14.1f}  {hor[name] / base[1]:6.2f}")


if __name__ == "__main__":
    main()
