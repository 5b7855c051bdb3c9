"""``snocp solve`` (and ``snocp.solve``): build what the problem needs, run every mode on the same
episodes, write results."""

from __future__ import annotations

import shutil
import sys
from dataclasses import replace
from functools import partial
from pathlib import Path

from snocp.model import export
from snocp.problem import Problem, load_problem
from snocp.runs import folders as runs
from snocp.runs import report
from snocp.runs.controller import goal_state
from snocp.runs.pipeline import build
from snocp.runs.workers import Workers, connect_ray, evaluate, started
from snocp.util.artifacts import atomic_path


def solve(
    problem: Problem | str | Path,
    results_dir: str | Path = "results",
    force: bool = False,
    goal=None,
    episodes: int | None = None,
    modes: tuple[str, ...] | None = None,
    progress: bool = True,
    workers: int = 1,
    ray_address: str | None = None,
) -> dict:
    """Run ``snocp solve``; return the metrics dict, also written to the run's folder
    ``<results>/<name>/runs/<id>/metrics.json`` (``<results>/<name>/latest`` points to it). ``problem``:
    a :class:`Problem` or the path of its file. With ``ray_address`` ("local" starts a cluster
    here, or a cluster's address) the episodes, the model's fits and the aggregation rounds'
    episodes run on Ray (the same figures; docs/cluster.md)."""
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    info = runs.describe(
        problem,
        "solve",
        {
            "goal": None if goal is None else [float(g) for g in goal],
            "episodes": episodes,
            "modes": list(modes) if modes else None,
            "workers": workers,
            "ray": ray_address,
            "force": force or None,
        },
    )
    if modes:
        problem = replace(problem, evaluation=replace(problem.evaluation, modes=tuple(modes)))
    if goal is not None:
        goal_state(problem, goal)  # validates the goal before any work
    modes = problem.evaluation.modes
    if ray_address is not None:
        connect_ray(ray_address)  # before any work: Ray missing or the cluster unreachable fails now
    load = partial(build, problem, results_dir, force=force, progress=progress, ray_address=ray_address)
    with started(problem, modes, workers, ray_address, load) as (pool, artifacts):
        from snocp.runs import plots  # noqa: F401                  (matplotlib: while the workers start, too)

        if progress:
            n = episodes or problem.evaluation.episodes
            where = f"on {workers} worker(s)" + (f" of Ray ({ray_address})" if ray_address else "")
            print(f"running {n} episodes x {len(modes)} modes ({', '.join(modes)}) {where}", file=sys.stderr)
        results = evaluate(problem, artifacts, modes, episodes, goal=goal, workers=pool, progress=progress)
        m = _write(problem, results_dir, info, artifacts, results, goal, pool)
    return m


def _write(problem: Problem, results_dir, info: dict, artifacts, results: dict, goal, pool: Workers) -> dict:
    """The run's folder: metrics, tables, steps.csv, the exported functions and the plots (drawn
    on ``pool``'s idle workers too)."""
    from snocp.runs import plots  # deferred: matplotlib

    m = report.metrics(problem.name, artifacts.model_info, results)
    m["goal"] = None if goal is None else [float(g) for g in goal]
    m["run"] = {**info, "cache": artifacts.cache_summary()}
    if artifacts.rounds:  # data.aggregation: one entry per round
        m["aggregation"] = {"rounds": artifacts.rounds, **(artifacts.selection or {})}
    with runs.new_run(results_dir, problem.name, "solve") as out_dir:
        m["results_dir"] = str(runs.final_path(out_dir))
        for fname in export.FUNCTION_FILES.values():  # the exported functions, beside the results
            with atomic_path(out_dir / fname) as tmp:
                shutil.copyfile(artifacts.export_dir / fname, tmp)
        report.write(out_dir, m, results, problem)
        plots.write(out_dir, results, problem, pool.render)
        if artifacts.rounds:
            plots.aggregation_plot(artifacts.rounds, out_dir / "aggregation.png", problem.name, artifacts.selection)
    return m
