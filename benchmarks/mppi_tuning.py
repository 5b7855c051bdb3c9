"""MPPI tuned as its users would: a sweep of pytorch-mppi settings on a problem's seeded episodes.

Every setting runs the problem's own seeded episodes (``snocp.runs.episode.episode_setup``, the
episodes ``snocp solve`` and ``snocp compare`` run) on the learned model of the problem's cached
pipeline, in this one process, torch at one thread. The structured mode runs the same episodes
first in the same process, so the step-time ratio compares like with like. Per setting it prints:

- success (episodes meeting ``evaluation.success``), the final error median (as ``compare``);
- ``goal_ok``: episodes whose goal entries (``task.goal_indices``; if none, ``task.angle_indices``;
  if none, all) end within tolerance, and ``rest_ok``: episodes whose other checked entries (velocities) do: this
  says what fails (e.g. near the goal angles but still moving faster than the velocity tolerance);
- the median final |error| of those two groups (the largest entry of each);
- step time median and p90 (ms, one thread) and its ratio to structured's median (structured is
  timed again just before each setting, on the same episodes, as the machine's load may change);
- the compute budget: model rows rolled out per control step (iterations x samples x horizon).

Settings are ``key=value`` lists, one per ``--set`` (or a named ``--grid``); keys are the fields
of the problem file's ``mppi`` section (docs/pipeline.md): num_samples (K), lambda, sigma
(noise_sigma: one value for every control, or ``a:b`` per control), horizon (T), terminal_weight,
variant (mppi, smppi, kmppi), iterations, sample_null_action, noise_abs_cost, bound_penalty,
w_action_seq_cost, delta_t, num_support_pts, kernel_sigma, seed. A setting is written over the
problem's ``mppi`` section and the controller built from it as ``snocp compare`` builds it
(``snocp.problem.modes``), so unset keys keep the problem file's values (and the fields' defaults), and a
setting found here goes into the problem file as it is.

    python benchmarks/mppi_tuning.py problems/arm_reach.yaml --grid coarse [--episodes 10]
    python benchmarks/mppi_tuning.py problems/arm_reach.yaml --set K=1000,lambda=1,sigma=0.5 --set ...
    python benchmarks/mppi_tuning.py problems/arm_reach.yaml --grid best --json out.jsonl
    python benchmarks/mppi_tuning.py problems/arm_reach.yaml --set K=1000,T=20,sigma=0.12:0.04,lambda=0.05 --per-episode

The grids (``--grid NAME``, see ``GRIDS``) are the ones docs/studies/mppi.md reports.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import replace

import numpy as np
import torch

ALIASES = {
    "K": "num_samples",
    "samples": "num_samples",
    "T": "horizon",
    "lam": "lambda",
    "tw": "terminal_weight",
    "null": "sample_null_action",
    "abs": "noise_abs_cost",
    "it": "iterations",
}
INT_KEYS = {"num_samples", "horizon", "iterations", "num_support_pts", "seed"}
BOOL_KEYS = {"sample_null_action", "noise_abs_cost"}
STR_KEYS = {"variant"}


def _grid(**axes) -> list[dict]:
    keys = list(axes)
    return [dict(zip(keys, vals)) for vals in itertools.product(*axes.values())]


GRIDS = {
    # the problem file's setting, as snocp compare runs it
    "file": [{}],
    # arm, coarse: pytorch-mppi's README knobs (lambda, noise, samples) at the OCP's horizon
    "coarse": _grid(num_samples=[1000], **{"lambda": [0.01, 0.1, 1.0, 10.0]}, sigma=[0.15, 0.5, 1.0]),
    # arm, smoothing (README: "Explicit smoothing algorithms"): KMPPI's control points and kernel
    # width (in steps; the points are T/(n-1) steps apart), SMPPI's rate noise
    "smooth": (
        _grid(
            variant=["kmppi"], num_support_pts=[5], kernel_sigma=[4.0, 7.0], **{"lambda": [0.1, 1.0]}, sigma=[0.15, 0.3]
        )
        + _grid(
            variant=["kmppi"],
            num_support_pts=[10],
            kernel_sigma=[2.0, 3.0],
            **{"lambda": [0.1, 1.0]},
            sigma=[0.15, 0.3],
        )
        + _grid(
            variant=["smppi"], w_action_seq_cost=[0.0, 1.0], delta_t=[0.05], **{"lambda": [0.1, 1.0]}, sigma=[0.5, 2.0]
        )
    ),
    # arm, SMPPI refined around the smooth grid's best (rate noise 0.5 N m/s, lambda 0.1)
    "smppi": _grid(
        variant=["smppi"],
        delta_t=[0.05],
        w_action_seq_cost=[0.0, 10.0],
        **{"lambda": [0.01, 0.03, 0.1]},
        sigma=[0.2, 0.35, 0.5],
    ),
    # arm, plain MPPI refined: less noise on the light outer joint, a shorter horizon
    "refine": _grid(
        num_samples=[1000], sigma=[(0.15, 0.05), (0.1, 0.03)], horizon=[20, 30], **{"lambda": [0.03, 0.1, 0.3]}
    ),
    # arm, the refined settings on all episodes, and the budget they need (K, T)
    "best": (
        [{}]
        + [
            dict(num_samples=k, horizon=t, sigma=(0.15, 0.05), **{"lambda": 0.1})
            for k, t in ((1000, 20), (1000, 15), (2000, 20), (500, 20), (250, 20))
        ]
        + [
            dict(num_samples=1000, horizon=20, sigma=(0.1, 0.03), **{"lambda": 0.03}),
            dict(num_samples=1000, horizon=20, sigma=(0.12, 0.04), **{"lambda": 0.05}),
        ]
    ),
    # arm, the best of "best" with a stronger terminal cost (README: near the goal but not reaching it)
    "terminal": (
        [
            dict(num_samples=1000, horizon=20, sigma=sg, terminal_weight=tw, **{"lambda": lam})
            for sg, lam in (((0.12, 0.04), 0.05), ((0.15, 0.05), 0.1))
            for tw in (3.0, 10.0)
        ]
        + [dict(num_samples=1000, horizon=25, sigma=(0.12, 0.04), terminal_weight=10.0, **{"lambda": 0.05})]
    ),
    # arm, the best setting with other noise seeds, 4x the samples, and KMPPI's smoothing on top
    "check": (
        [dict(num_samples=1000, horizon=20, sigma=(0.12, 0.04), seed=sd, **{"lambda": 0.05}) for sd in (1, 2)]
        + [
            dict(num_samples=4000, horizon=20, sigma=(0.12, 0.04), **{"lambda": 0.05}),
            dict(
                num_samples=1000,
                horizon=20,
                sigma=(0.12, 0.04),
                variant="kmppi",
                num_support_pts=7,
                kernel_sigma=3.0,
                **{"lambda": 0.05},
            ),
        ]
    ),
    # arm, docs/studies/mppi.md's summary table: the file, the coarse and the refined best, their budgets, seeds
    "final": (
        [
            {},
            dict(num_samples=1000, sigma=(0.15,), **{"lambda": 0.1}),
            dict(num_samples=1000, sigma=(0.15, 0.05), **{"lambda": 0.1}),
            dict(variant="smppi", delta_t=0.05, num_samples=1000, sigma=(0.2,), **{"lambda": 0.01}),
        ]
        + [
            dict(num_samples=k, horizon=20, sigma=(0.12, 0.04), seed=sd, **{"lambda": 0.05})
            for k, sd in ((1000, 0), (1000, 1), (1000, 2), (500, 0), (4000, 0))
        ]
    ),
    # cart-pole swing-up (no mppi section: K 500, lambda 1, sigma 5 N, T 50): what the arm's
    # sweep and docs/results.md's four settings did not try: smoothing and a stronger terminal cost
    "cartpole": [
        {},
        dict(num_samples=1000, sigma=10.0, terminal_weight=10.0, **{"lambda": 1.0}),
        dict(num_samples=1000, sigma=10.0, variant="kmppi", num_support_pts=8, kernel_sigma=4.0, **{"lambda": 1.0}),
        dict(num_samples=1000, sigma=100.0, variant="smppi", delta_t=0.05, **{"lambda": 1.0}),
    ],
}


def parse_setting(text: str) -> dict:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, _, val = item.partition("=")
        key = ALIASES.get(key.strip(), key.strip())
        val = val.strip()
        if key in INT_KEYS:
            out[key] = int(float(val))
        elif key in BOOL_KEYS:
            out[key] = val.lower() in ("1", "true", "yes", "on")
        elif key in STR_KEYS:
            out[key] = val
        elif key == "sigma":
            out[key] = tuple(float(v) for v in val.split(":"))
        else:
            out[key] = float(val)
    return out


def label(setting: dict) -> str:
    inv = {"num_samples": "K", "horizon": "T", "terminal_weight": "tw", "iterations": "it"}
    parts = []
    for k, v in setting.items():
        if isinstance(v, (tuple, list)):
            v = ":".join(f"{x:g}" for x in v)
        elif isinstance(v, float):
            v = f"{v:g}"
        parts.append(f"{inv.get(k, k)}={v}")
    return ",".join(parts) or "(problem file)"


def with_setting(problem, setting: dict):
    """The problem with ``setting`` written over its ``mppi`` section's fields."""
    import dataclasses

    s = dict(setting)
    if "lambda" in s:
        s["lambda_"] = s.pop("lambda")
    if "sigma" in s:
        sigma = tuple(np.atleast_1d(np.asarray(s.pop("sigma"), float)).tolist())
        s["noise_sigma"] = sigma * problem.nu if len(sigma) == 1 else sigma
    fields = {f.name for f in dataclasses.fields(problem.mppi)}
    unknown = sorted(set(s) - fields)
    if unknown:
        raise SystemExit(
            f"mppi_tuning: unknown setting key(s) {', '.join(unknown)} (the mppi fields: "
            f"{', '.join(sorted(fields - {'lambda_', 'noise_sigma'}))}, lambda, sigma)"
        )
    return replace(problem, mppi=replace(problem.mppi, **s))


def make_controller(problem, checkpoint, setting: dict):
    """The mppi mode's controller as ``snocp compare`` builds it (``snocp.problem.modes``, from the problem
    file's ``mppi`` section), with ``setting`` written over that section."""
    from snocp.control.factory import BUILDERS

    return BUILDERS["mppi"](with_setting(problem, setting), None, checkpoint)


def summarize(problem, episodes, ref_ms: float | None, budget: int | None) -> dict:
    from snocp.runs.episode import wrapped_error

    tol = np.array(problem.evaluation.success.tolerance, float)
    checked = np.isfinite(tol)
    gidx = np.zeros(problem.nx, bool)
    gidx[list(problem.task.goal_indices) or list(problem.task.angle_indices) or list(range(problem.nx))] = True
    gsel, rsel = checked & gidx, checked & ~gidx
    ok_g, ok_r, err_g, err_r = [], [], [], []
    for e in episodes:
        err = np.abs(wrapped_error(problem, e.X[-1], e.goal))
        ok_g.append(bool(np.all(err[gsel] <= tol[gsel])))
        ok_r.append(bool(np.all(err[rsel] <= tol[rsel])))
        err_g.append(float(np.max(err[gsel])) if gsel.any() else float("nan"))
        err_r.append(float(np.max(err[rsel])) if rsel.any() else float("nan"))
    ms = np.array([r.step_time * 1e3 for e in episodes for r in e.records])
    med = float(np.median(ms))
    return {
        "episodes": len(episodes),
        "success": int(sum(e.success for e in episodes)),
        "final_error_median": float(np.median([e.final_error for e in episodes])),
        "goal_ok": int(sum(ok_g)),
        "rest_ok": int(sum(ok_r)),
        "goal_err_median": float(np.median(err_g)),
        "rest_err_median": float(np.median(err_r)),
        "cost_median": float(np.median([e.cost for e in episodes])),
        "step_ms_median": med,
        "step_ms_p90": float(np.percentile(ms, 90)),
        "ratio_to_structured": med / ref_ms if ref_ms else float("nan"),
        "rollouts_per_step": budget,
    }


def per_episode(problem, episodes) -> list[str]:
    """One line per episode: start-goal distance, goal / other errors at 1/2, 2/3, 5/6 and all of
    the episode, the share of its last second within tolerance, the largest control change there."""
    from snocp.runs.episode import _within, wrapped_error

    tol = np.array(problem.evaluation.success.tolerance, float)
    checked = np.isfinite(tol)
    gidx = np.zeros(problem.nx, bool)
    gidx[list(problem.task.goal_indices) or list(problem.task.angle_indices) or list(range(problem.nx))] = True
    gsel, rsel = checked & gidx, checked & ~gidx
    last = max(1, int(round(1.0 / problem.env.dt)))
    out = [
        "| episode | start-goal distance | success | goal error at 1/2, 2/3, 5/6, end | other error at 1/2, 2/3, "
        "5/6, end | share of the last 1 s within tolerance | largest control change per step, last 1 s |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in episodes:
        err = np.abs(wrapped_error(problem, e.X, e.goal))
        n = len(e.X) - 1
        at = [n // 2, (2 * n) // 3, (5 * n) // 6, n]
        fmt = lambda sel, err=err, at=at: " / ".join(f"{err[k][sel].max():.3g}" if sel.any() else "-" for k in at)
        du = np.abs(np.diff(e.U[-last:], axis=0)).max() if len(e.U) > 1 else float("nan")
        out.append(
            f"| {e.index} | {err[0][gsel].max() if gsel.any() else float('nan'):.2f} | {'yes' if e.success else 'no'} "
            f"| {fmt(gsel)} | {fmt(rsel)} | {np.mean(_within(problem, e.X[-last:], e.goal)):.2f} | {du:.2f} |"
        )
    return out


COLUMNS = (
    "setting",
    "success",
    "final_error_median",
    "goal_ok",
    "rest_ok",
    "goal_err_median",
    "rest_err_median",
    "step_ms_median",
    "step_ms_p90",
    "ratio_to_structured",
    "rollouts_per_step",
)


def row(name: str, m: dict) -> str:
    n = m["episodes"]
    cells = [
        name,
        f"{m['success']}/{n}",
        f"{m['final_error_median']:.3g}",
        f"{m['goal_ok']}/{n}",
        f"{m['rest_ok']}/{n}",
        f"{m['goal_err_median']:.3g}",
        f"{m['rest_err_median']:.3g}",
        f"{m['step_ms_median']:.3g}",
        f"{m['step_ms_p90']:.3g}",
        f"{m['ratio_to_structured']:.3g}",
        "-" if m["rollouts_per_step"] is None else f"{m['rollouts_per_step']}",
    ]
    return "| " + " | ".join(cells) + " |"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("problem", help="problem file, e.g. problems/arm_reach.yaml")
    ap.add_argument("--grid", action="append", default=[], choices=sorted(GRIDS), help="a named list of settings")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        dest="settings",
        metavar="K=V,...",
        help="one setting (repeatable), e.g. K=1000,lambda=1,sigma=0.5,T=30",
    )
    ap.add_argument(
        "--episodes", type=int, default=None, help="first N of the problem's seeded episodes (default: all)"
    )
    ap.add_argument("--steps", type=int, default=None, help="override evaluation.steps")
    ap.add_argument("--results-dir", default="results", help="where the cached data, model and export live")
    ap.add_argument("--no-structured", action="store_true", help="skip the structured reference run")
    ap.add_argument("--per-episode", action="store_true", help="also print each MPPI episode's errors over time")
    ap.add_argument("--json", default=None, help="append one JSON line per setting to this file")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    from snocp.control.factory import make_mpc
    from snocp.problem import load_problem
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup, run_episode
    from snocp.runs.pipeline import build

    problem = load_problem(args.problem)
    if args.steps:
        problem = replace(problem, evaluation=replace(problem.evaluation, steps=args.steps))
    artifacts = build(problem, args.results_dir, progress=False)
    setup = episode_setup(problem, args.episodes)
    settings = [s for g in args.grid for s in GRIDS[g]] + [parse_setting(s) for s in args.settings]
    if not settings:
        settings = GRIDS["file"]

    def run(mpc, mode):
        ctrl = Controller(problem, mpc, mode, artifacts)
        return [run_episode(problem, ctrl, i, x0, g, seed) for i, (x0, g, seed) in enumerate(setup)]

    print(
        f"# {problem.name}: {len(setup)} episodes x {problem.evaluation.steps} steps, one thread; "
        f"success = {problem.evaluation.success.kind} within {list(problem.evaluation.success.tolerance)}"
    )
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    ref = None
    if not args.no_structured:
        t0 = time.time()
        m = summarize(
            problem,
            run(make_mpc(problem, artifacts.export_dir, "structured", artifacts.checkpoint), "structured"),
            None,
            None,
        )
        ref = m["step_ms_median"]
        m["ratio_to_structured"] = 1.0
        print(row("structured", m), flush=True)
        print(f"  structured: {time.time() - t0:.0f} s", file=sys.stderr)
    for s in settings:
        t0 = time.time()
        if ref is not None:  # the machine's load changes: time structured again beside each setting
            again = summarize(
                problem,
                run(make_mpc(problem, artifacts.export_dir, "structured", artifacts.checkpoint), "structured"),
                None,
                None,
            )
            ref = again["step_ms_median"]
        mpc = make_controller(problem, artifacts.checkpoint, s)
        eps = run(mpc, "mppi")
        m = summarize(problem, eps, ref, mpc.rollouts_per_step)
        m["structured_step_ms_median"] = ref
        print(row(label(s), m), flush=True)
        if args.per_episode:
            print("\n".join(["", f"{label(s)}, per episode:", *per_episode(problem, eps), ""]), flush=True)
        print(f"  {label(s)}: {time.time() - t0:.0f} s", file=sys.stderr)
        if args.json:
            with open(args.json, "a") as f:
                f.write(
                    json.dumps(
                        {
                            "problem": problem.name,
                            "setting": {k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
                            **m,
                        }
                    )
                    + "\n"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
