"""``snocp compare``: every controller on the same seeded episodes, in parallel, one table.

Modes: structured, autodiff_sqp, fd_sqp (the same network and the same SQP, three sources of
the linearisation: learned A and B, autodiff and finite-difference Jacobians), autodiff, fd
(IPOPT on the full NLP with exact derivatives: the usual way to solve it), oracle (the same OCP
on the plant's true equations) and mppi (sampling on the same learned model).
Episodes are independent jobs (mode, episode) on a process pool (or Ray's: ``--ray``); each is
seeded by its own start, goal and reset seed, so the numbers do not depend on the worker count
(timings do: with more workers than cores, episodes share cores; use ``--workers 1`` for clean
timings).
"""

from __future__ import annotations

import csv
import io
from functools import partial
from pathlib import Path

from snocp.control.factory import has_oracle
from snocp.problem import Problem
from snocp.problem.modes import COMPARE_MODES, MODES
from snocp.runs import folders as runs
from snocp.runs import report
from snocp.runs.episode import Episode
from snocp.runs.pipeline import build
from snocp.runs.workers import connect_ray, evaluate, started
from snocp.util.artifacts import atomic_path, write_json, write_text


def available_modes(problem: Problem, modes: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The modes to compare (default: every mode the table marks for compare) that this problem
    supports (``oracle`` needs the plant's true dynamics)."""
    modes = modes or COMPARE_MODES
    return tuple(m for m in modes if not MODES[m].needs_oracle or has_oracle(problem))


COLUMNS = (
    "mode",
    "success_rate",
    "final_error_median",
    "closed_loop_cost_median",
    "step_time_ms_median",
    "step_time_ms_p90",
    "step_time_ms_mean",
    "step_time_ratio_to_structured",
    "solver_time_ms_median",
    "solver_iterations_median",
    "failures",
    "fallback_steps",
    "mean_env_return",
)


def rows(results: dict[str, list[Episode]]) -> list[dict]:
    out = []
    ref = (
        report.mode_metrics(results["structured"])["step_time_ms"]["median"]
        if "structured" in results
        else float("nan")
    )
    for mode, eps in results.items():
        m = report.mode_metrics(eps)
        out.append(
            {
                "mode": mode,
                "success_rate": m["success_rate"],
                "final_error_median": m["final_error"]["median"],
                "closed_loop_cost_median": m["closed_loop_cost"]["median"],
                "step_time_ms_median": m["step_time_ms"]["median"],
                "step_time_ms_p90": m["step_time_ms"]["p90"],
                "step_time_ms_mean": m["step_time_ms"]["mean"],
                "step_time_ratio_to_structured": m["step_time_ms"]["median"] / ref,
                "solver_time_ms_median": m["solver_time_ms"]["median"],
                "solver_iterations_median": (
                    m["solver_iterations"]["median"] if MODES[mode].iterates else float("nan")
                ),
                "failures": sum(not e.success for e in eps),
                "fallback_steps": m["fallback_steps"],
                "mean_env_return": m["mean_env_return"],
            }
        )
    return out


def markdown(table_rows: list[dict]) -> str:
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    return head + "".join("| " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |\n" for r in table_rows)


def _plots(out_dir: Path, problem: Problem, results: dict[str, list[Episode]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from snocp.runs.plots import overlay_plot  # deferred: matplotlib

    modes = list(results)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    axes[0].boxplot([[r.step_time * 1e3 for e in results[m] for r in e.records] for m in modes], showfliers=False)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("MPC step time [ms] (log)")
    axes[1].boxplot([[e.cost for e in results[m]] for m in modes])
    axes[1].set_ylabel("closed-loop cost per episode")
    for ax in axes:
        ax.set_xticks(range(1, len(modes) + 1), modes, rotation=30, ha="right")
        ax.grid(alpha=0.3)
    fig.suptitle(f"{problem.name}: {len(results[modes[0]])} episodes per mode")
    fig.tight_layout()
    with atomic_path(out_dir / "compare_distributions.png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    overlay_plot(
        {m: eps[0] for m, eps in results.items() if eps},
        problem,
        f"{problem.name} - episode 0, all modes",
        out_dir / "compare_states.png",
    )


def compare(
    problem: Problem,
    results_dir: str | Path = "results",
    episodes: int | None = None,
    workers: int = 2,
    modes: tuple[str, ...] | None = None,
    progress: bool = True,
    force: bool = False,
    ray_address: str | None = None,
) -> tuple[list[dict], dict]:
    """Every mode on the same episodes; returns (the table's rows, the run's record) and writes
    compare.csv, compare.md, compare.json and the plots into a new run folder. ``ray_address``: as
    :func:`snocp.runs.solve.solve`'s (the episodes, the model's fits and the aggregation rounds on Ray)."""
    info = runs.describe(
        problem,
        "compare",
        {
            "episodes": episodes,
            "modes": list(modes) if modes else None,
            "workers": workers,
            "ray": ray_address,
            "force": force or None,
        },
    )
    modes = available_modes(problem, modes)
    if not modes:
        raise ValueError(f"{problem.path}: no mode left to compare on {problem.env.id}")
    if ray_address is not None:
        connect_ray(ray_address)  # before any work: Ray missing or the cluster unreachable fails now
    load = partial(build, problem, results_dir, force=force, progress=progress, ray_address=ray_address)
    with started(problem, modes, workers, ray_address, load) as (pool, artifacts):
        info["cache"] = artifacts.cache_summary()
        results = evaluate(problem, artifacts, modes, episodes, workers=pool, progress=progress)
    table_rows = rows(results)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows(table_rows)
    with runs.new_run(results_dir, problem.name, "compare") as out_dir:
        info["results_dir"] = str(runs.final_path(out_dir))
        write_text(out_dir / "compare.csv", buf.getvalue())
        write_text(out_dir / "compare.md", markdown(table_rows))
        write_json(
            out_dir / "compare.json",
            {"problem": problem.name, "run": info, "modes": {m: report.mode_metrics(e) for m, e in results.items()}},
        )
        _plots(out_dir, problem, results)
    return table_rows, info


def text_table(table_rows: list[dict]) -> str:
    """The compare table aligned for a terminal (the markdown goes to compare.md)."""
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    short = {c: c.replace("_median", " med").replace("_ms", " ms").replace("_", " ") for c in COLUMNS}
    return report.aligned([short[c] for c in COLUMNS], [[fmt(r[c]) for c in COLUMNS] for r in table_rows])
