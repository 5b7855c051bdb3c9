"""``snocp sweep``: a problem's modes on many held-out episodes, their success and spread, and a
check against stored floors (a floors file such as the repository's ``benchmarks/floors.yaml``).

Each episode draws its start, goal and reset seed from ``--seed`` (in place of the file's
``evaluation.seed``), so a sweep sees episodes the problem file was never tuned on. The model
is the file's (built or taken from the cache). Prints one row per mode (success, the env
return's mean and spread, the final error's median and spread, the step time) and the
failed episodes, and writes every episode to ``--out`` (JSON). ``--set`` changes the problem,
and the model with it where the field is in the model's hash (with aggregation rounds, which run
the controller, a controller field too, unless ``data.aggregation.controller`` sets it for the
rounds); ``--eval-set`` changes a controller section for the
episodes only, on the model of the file as it is.

    snocp sweep problems/mountain_car.yaml [--seed 1000] [--episodes 100] [--modes structured,autodiff]
    snocp sweep problems/chain8_reach.yaml --eval-set structured.disturbance_gain=0.6   # the file's model
    snocp sweep --check [NAME ...]      # the floors' problems, with the floors' settings
    snocp sweep --check --ci            # the floors marked ci: true (what .ci/run checks)
    snocp sweep --check --ci --record   # record every episode's figures as the baseline
    snocp sweep --check --ci --baseline # ... and fail on any episode that differs from it

The floors file (``--floors``, default ``benchmarks/floors.yaml``) and its baselines are
:mod:`snocp.runs.floors`'s.

``--check`` exits with status 1 when a mode falls below a floor, naming the problem, the mode,
the figure and the floor; with ``--baseline`` also when any episode's success, steps, solver
iterations, final error, closed-loop cost or return differs from the recorded baseline beyond
float noise (the guard for changes that must keep behaviour). Bad input (a seed that is not held
out, an unknown floor, a bad ``--set``) is a one-line ConfigError.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import multiprocessing as mp
import sys
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from snocp.problem import load_problem
from snocp.problem.modes import MODE_NAMES
from snocp.runs.floors import FLOORS, against_baseline, below_floors, load_floors, record_baseline
from snocp.runs.folders import describe
from snocp.runs.pipeline import build
from snocp.runs.report import plan_outcomes
from snocp.runs.workers import connect_ray, evaluate, ray_help
from snocp.util.artifacts import write_json
from snocp.util.errors import ConfigError

EVAL_SECTIONS = ("ocp", "structured", "task", "evaluation", "mppi")  # what --eval-set may change


def summary(episodes) -> dict:
    """A mode's figures over its episodes: success, the env return and the final error with their spread."""
    ret = np.array([e.env_return for e in episodes], float)
    err = np.array([e.final_error for e in episodes], float)
    step_ms = np.array([r.step_time * 1e3 for e in episodes for r in e.records], float)
    out = {
        "episodes": len(episodes),
        "successes": int(sum(e.success for e in episodes)),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "mean_env_return": float(ret.mean()),
        "env_return_min": float(ret.min()),
        "env_return_p10": float(np.percentile(ret, 10)),
        "env_return_std": float(ret.std()),
        "final_error_median": float(np.median(err)),
        "final_error_p90": float(np.percentile(err, 90)),
        "final_error_max": float(err.max()),
        "step_ms_median": float(np.median(step_ms)) if len(step_ms) else float("nan"),
        "step_ms_p90": float(np.percentile(step_ms, 90)) if len(step_ms) else float("nan"),
        "failed": [
            {"index": e.index, "steps": len(e.U), "env_return": e.env_return, "final_error": e.final_error}
            for e in episodes
            if not e.success
        ],
    }
    plans = plan_outcomes(episodes)
    if plans:
        out["plans"] = plans
    return out


def sweep(
    problem,
    artifacts,
    modes: tuple[str, ...],
    seed: int,
    episodes: int,
    workers: int = 1,
    progress: bool = True,
    ray_address: str | None = None,
) -> dict:
    """Every mode on ``episodes`` episodes drawn from ``seed``: the summary per mode and every episode
    (on Ray with ``ray_address``: the same episodes)."""
    q = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=episodes))
    results = evaluate(q, artifacts, modes, episodes, workers=workers, progress=progress, ray_address=ray_address)
    return {
        "problem": str(problem.path),
        "name": problem.name,
        "seed": seed,
        "episodes": episodes,
        "model": artifacts.model_info.get("hash"),
        "modes": {m: summary(eps) for m, eps in results.items()},
        "episode_records": {
            m: [
                {
                    "index": e.index,
                    "success": bool(e.success),
                    "steps": len(e.U),
                    "env_return": e.env_return,
                    "final_error": e.final_error,
                    "cost": e.cost,
                    "iterations": int(sum(r.iterations for r in e.records)),
                }
                for e in eps
            ]
            for m, eps in results.items()
        },
    }


def print_result(result: dict) -> None:
    settings = f", {' '.join(result.get('settings', []))}" if result.get("settings") else ""
    print(
        f"{result['problem']}: model {result['model']}, {result['episodes']} episodes of seed "
        f"{result['seed']}{settings}"
    )
    print("| mode | success | env return mean (min, p10, std) | final error median (p90, max) | step ms median (p90) |")
    print("|---|---|---|---|---|")
    for mode, s in result["modes"].items():
        print(
            f"| {mode} | {s['successes']}/{s['episodes']} = {s['success_rate']:.2f} | "
            f"{s['mean_env_return']:.2f} ({s['env_return_min']:.2f}, {s['env_return_p10']:.2f}, "
            f"{s['env_return_std']:.2f}) | {s['final_error_median']:.4f} ({s['final_error_p90']:.4f}, "
            f"{s['final_error_max']:.4f}) | {s['step_ms_median']:.2f} ({s['step_ms_p90']:.2f}) |"
        )
    for mode, s in result["modes"].items():
        if s.get("plans"):
            print(f"  plans: {mode}: " + ", ".join(f"{n} {k}" for k, n in s["plans"].items()))
    for mode, s in result["modes"].items():
        for f in s["failed"]:
            print(
                f"  failed: {mode} episode {f['index']}: {f['steps']} steps, return {f['env_return']:.2f}, "
                f"final error {f['final_error']:.4f}"
            )


def write_result(result: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, result)


def run_one(
    problem_path: str,
    seed: int,
    episodes: int,
    modes: tuple[str, ...] | None,
    workers: int,
    results_dir: str,
    out: Path | None,
    progress: bool,
    settings: list[str] = (),
    ray_address: str | None = None,
    eval_settings: list[str] = (),
) -> dict:
    """One problem swept: built (its members' fits and aggregation rounds on Ray with
    ``ray_address``, as its episodes), printed and written to ``out``. ``eval_settings`` change
    the controller's sections after the build: the episodes run on the model of the file with
    ``settings`` alone."""
    built = load_problem(problem_path, settings=tuple(settings))
    problem = built
    if eval_settings:
        _check_eval_settings(eval_settings)
        problem = load_problem(problem_path, settings=tuple(settings) + tuple(eval_settings))
    if seed == problem.evaluation.seed:
        raise ConfigError(f"--seed: {seed} is {problem_path}'s evaluation.seed (not held out)")
    agg = problem.data.aggregation
    if agg is not None and agg.seed <= seed <= agg.seed + agg.rounds + 1:
        raise ConfigError(
            f"--seed: {seed} seeds one of {problem_path}'s aggregation rounds "
            f"({agg.seed}-{agg.seed + agg.rounds + 1}: training data, not held out)"
        )
    if ray_address is not None:
        connect_ray(ray_address)  # before any work: Ray missing or the cluster unreachable fails now
    artifacts = build(built, results_dir, progress=progress, ray_address=ray_address)
    t0 = time.monotonic()
    modes = modes or problem.evaluation.modes
    result = sweep(problem, artifacts, modes, seed, episodes, workers, progress, ray_address)
    result["seconds"] = time.monotonic() - t0
    result["settings"] = list(settings)
    if eval_settings:
        result["eval_settings"] = list(eval_settings)
    overrides = {"seed": seed, "episodes": episodes, "workers": workers, "ray": ray_address}
    result["run"] = describe(problem, "sweep", overrides)
    print_result(result)
    print(f"{time.monotonic() - t0:.0f} s", flush=True)
    named = list(settings) + [f"eval:{v}" for v in eval_settings]
    variant = "-" + hashlib.sha256(" ".join(named).encode()).hexdigest()[:8] if named else ""
    path = out or Path(results_dir) / "sweeps" / f"{problem.name}-seed{seed}-{episodes}{variant}.json"
    write_result(result, path)
    print(f"written: {path}")
    return result


def _check_eval_settings(eval_settings: list[str] | tuple[str, ...]) -> None:
    """``--eval-set`` reaches the controller's sections only: the model is the file's."""
    for item in eval_settings:
        section = item.partition("=")[0].partition(".")[0]
        if section not in EVAL_SECTIONS:
            raise ConfigError(
                f"--eval-set {item}: expected a field of {', '.join(EVAL_SECTIONS)} "
                f"(the model's sections take --set), got section {section!r}"
            )


def check_floors(name: str, entry: dict, args, failures: list[str], workers: int) -> list[dict]:
    """Sweep one floors entry on ``workers`` processes (its modes grouped by their episode count: a
    slow mode may sweep fewer), adding a line to ``failures`` for every figure below its floor;
    the sweeps' results."""
    groups: dict[int, list[str]] = {}
    for mode, limits in entry["floors"].items():
        groups.setdefault(int(limits.get("episodes", entry["episodes"])), []).append(mode)
    results = []
    for episodes, group in groups.items():
        result = run_one(
            str(Path(args.floors).resolve().parent.parent / entry["problem"]),
            entry["seed"],
            episodes,
            tuple(group),
            workers,
            args.results_dir,
            None,
            not args.quiet,
            ray_address=args.ray,
        )
        failures += below_floors(result, {m: entry["floors"][m] for m in group})
        results.append(result)
    return results


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """``snocp sweep``'s arguments."""
    ap.add_argument("problem", nargs="*", help="problem files (with --check: names in the floors file)")
    ap.add_argument(
        "--seed", type=int, default=1000, help="the episodes' seed (keep it off the file's evaluation.seed)"
    )
    ap.add_argument("--episodes", type=int, default=100, help="episodes per mode (default 100)")
    ap.add_argument("--modes", help="comma-separated modes (default: the file's evaluation.modes)")
    ap.add_argument("--workers", type=int, default=2, help="episode worker processes (default 2)")
    ap.add_argument("--ray", metavar="ADDRESS", help=ray_help())
    ap.add_argument("--results-dir", default="results", help="the results folder (cache and sweeps/; default results)")
    ap.add_argument(
        "--out",
        type=Path,
        help="the JSON to write (default: <results>/sweeps/<name>-seed<S>-<N>.json; "
        "with --set, a hash of the settings added to the name)",
    )
    ap.add_argument("--check", action="store_true", help="run the floors file's problems and check their floors")
    ap.add_argument("--ci", action="store_true", help="with --check: only the floors marked ci: true")
    ap.add_argument("--floors", type=Path, default=FLOORS, help=f"the floors file (default: {FLOORS})")
    ap.add_argument(
        "--record",
        action="store_true",
        help="with --check: write every episode's figures to baselines/NAME.json beside the floors file",
    )
    ap.add_argument(
        "--baseline",
        action="store_true",
        help="with --check: also fail when an episode's figures differ from the recorded baseline "
        "(a change that should keep behaviour, such as a refactor)",
    )
    ap.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a field of the problem, e.g. --set structured.disturbance_gain=0.3 (repeatable)",
    )
    ap.add_argument(
        "--eval-set",
        dest="eval_settings",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a field of the controller's sections (" + ", ".join(EVAL_SECTIONS) + ") for the episodes "
        "only: they run on the model of the file (and its --set fields), even where the aggregation "
        "rounds' hash covers the controller (repeatable)",
    )
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="with --check: build this many problems' models at a time (spawned processes), so that "
        "one problem's fit uses the core another leaves idle; each problem is swept once its model "
        "is built, on --workers processes beside the builds still running, so that no core idles once "
        "they end (default 1: each built when swept)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress output (the tables are still printed)")


def run(args: argparse.Namespace) -> int:
    """``snocp sweep``: 0, or 1 when a floor is missed or (with ``--baseline``) an episode changed."""
    modes = tuple(m.strip() for m in args.modes.split(",")) if args.modes else None
    unknown_modes = [m for m in modes or () if m not in MODE_NAMES]
    if unknown_modes:
        raise ConfigError(f"--modes: {unknown_modes[0]!r} is not a mode ({', '.join(MODE_NAMES)})")
    if args.check and args.eval_settings:
        raise ConfigError("--eval-set: not with --check (the floors are the files' own)")
    if args.jobs != 1 and (not args.check or args.ray):
        raise ConfigError("--jobs: only with --check, and not with --ray (the cluster runs the fits)")
    if not args.check:
        if not args.problem:
            raise ConfigError("sweep: give a problem file, or --check")
        for path in args.problem:
            run_one(
                path,
                args.seed,
                args.episodes,
                modes,
                args.workers,
                args.results_dir,
                args.out,
                not args.quiet,
                args.settings,
                args.ray,
                args.eval_settings,
            )
        return 0
    return check(args)


def _build_one(problem_path: str, results_dir: str) -> str:
    """A spawned process's job: the problem's model built into the cache."""
    build(load_problem(problem_path), results_dir, progress=False)
    return problem_path


def start_builds(pool: ProcessPoolExecutor, paths: dict[str, str], results_dir: str) -> dict[str, Future]:
    """The problems' models built on ``pool``, those with aggregation rounds (which run episodes
    between fits: the longest builds) first; each future's result is its problem's path, and a
    line is printed when it is done."""
    t0 = time.monotonic()
    order = sorted(paths, key=lambda name: load_problem(paths[name]).data.aggregation is None)
    futures = {name: pool.submit(_build_one, paths[name], results_dir) for name in order}
    for name, future in futures.items():
        future.add_done_callback(
            lambda f, name=name: (
                print(f"built: {name} ({time.monotonic() - t0:.0f} s)", flush=True) if f.exception() is None else None
            )
        )
    return futures


def check(args: argparse.Namespace) -> int:
    """``--check``: every (or every ``--ci``) floors entry swept and held against its floors."""
    table = load_floors(args.floors)
    unknown = [n for n in args.problem if n not in table]
    if unknown:
        raise ConfigError(f"{args.floors}: {unknown[0]!r} is not in it (there: {', '.join(table)})")
    names = args.problem or [n for n, e in table.items() if e.get("ci", False) or not args.ci]
    if args.jobs < 1:
        raise ConfigError(f"--jobs: expected a count >= 1, got {args.jobs}")
    failures: list[str] = []
    changes: list[str] = []
    with contextlib.ExitStack() as stack:
        builds: dict[str, Future] = {}
        if args.jobs > 1:
            pool = stack.enter_context(ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")))
            root = Path(args.floors).resolve().parent.parent
            print(f"building {len(names)} problem(s)' models, {args.jobs} at a time", flush=True)
            builds = start_builds(pool, {n: str(root / table[n]["problem"]) for n in names}, args.results_dir)
            stack.callback(lambda: [f.cancel() for f in builds.values()])  # on an error: no new builds
        for name in names:
            if builds:
                builds[name].result()  # its model is in the cache
            # All --workers processes even beside builds still running: the figures do not depend
            # on the count, and a sweep started on one would leave a core idle once they end.
            results = check_floors(name, table[name], args, failures, args.workers)
            if args.record:
                record_baseline(name, table[name], results, args.floors)
            elif args.baseline:
                changes += against_baseline(name, results, args.floors)
    for line in failures:
        print(f"below floor: {line}", file=sys.stderr)
    for line in changes:
        print(f"changed: {line}", file=sys.stderr)
    print(
        f"floors: {len(names)} problem(s), {len(failures)} below floor"
        + (f"; {len(changes)} episode(s) changed against the baseline" if args.baseline else "")
    )
    return 1 if failures or changes else 0
