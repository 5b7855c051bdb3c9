"""What the scaling benchmarks share: the markdown rows (one per mode of a solve result) and the
main of a one-axis sweep."""

from __future__ import annotations

DEFAULT_MODES = "structured,autodiff_sqp,autodiff"
HEADER = "| mode | success | step ms median | step ms p90 | solver ms median | {extra} | step time / structured's |"


def modes_arg(text: str) -> tuple[str, ...]:
    """--modes a,b,c: the modes to run; structured first (the ratios are to it)."""
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    return ("structured",) + tuple(m for m in modes if m != "structured")


def print_header(lead: list[str], extra: str = "val loss") -> None:
    cells = HEADER.format(extra=extra)
    print("| " + " | ".join(lead) + " " + cells)
    print("|" + "---|" * (len(lead) + cells.count("|") - 1))


def print_mode_rows(lead: list, res: dict, extra: str = "val_loss", success: bool = True) -> list[dict]:
    """One row per mode of ``res`` after the ``lead`` cells; ``extra`` is the column before the
    ratio: the model's validation loss, or the median IPOPT iterations of the mode. ``success``
    False prints "-" (a timing-only run too short to reach the goal)."""
    m = res["modes"]
    ref = m["structured"]["step_time_ms"]["median"]
    for mode, s in m.items():
        cell = f"{res['model']['val_loss']:.3g}" if extra == "val_loss" else f"{s['solver_iterations']['median']:.0f}"
        cells = [
            *lead,
            mode,
            f"{s['success_rate']:.2f}" if success else "-",
            f"{s['step_time_ms']['median']:.2f}",
            f"{s['step_time_ms']['p90']:.2f}",
            f"{s['solver_time_ms']['median']:.2f}",
            cell,
            f"{s['step_time_ms']['median'] / ref:.2f}",
        ]
        print("| " + " | ".join(str(c) for c in cells) + " |", flush=True)
    return [
        {
            "mode": mode,
            "step_ms_median": s["step_time_ms"]["median"],
            "step_ms_p90": s["step_time_ms"]["p90"],
            "solver_ms_median": s["solver_time_ms"]["median"],
            "success_rate": s["success_rate"] if success else None,
        }
        for mode, s in m.items()
    ]


def save_sweep(name: str, column: str, points: list[tuple], results_dir: str = "results") -> None:
    """Write results/benchmarks/<name>.csv (one row per value and mode) and <name>.png: the
    median step time (band to p90) of each mode against ``column``, log-log."""
    import csv
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from snocp.problem.modes import color as mode_color
    from snocp.util.artifacts import atomic_path

    out = Path(results_dir) / "benchmarks"
    out.mkdir(parents=True, exist_ok=True)
    fields = [column, "mode", "step_ms_median", "step_ms_p90", "solver_ms_median", "success_rate"]
    with atomic_path(out / f"{name}.csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for value, row in points:
            w.writerow({column: value, **row})
    fig, ax = plt.subplots(figsize=(6, 4))
    for mode in dict.fromkeys(r["mode"] for _, r in points):
        xs = [v for v, r in points if r["mode"] == mode]
        med = [r["step_ms_median"] for v, r in points if r["mode"] == mode]
        p90 = [r["step_ms_p90"] for v, r in points if r["mode"] == mode]
        ax.plot(xs, med, "o-", color=mode_color(mode), label=mode)
        ax.fill_between(xs, med, p90, color=mode_color(mode), alpha=0.15)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(sorted({v for v, _ in points}), [str(v) for v in sorted({v for v, _ in points})])
    ax.set_xlabel(column)
    ax.set_ylabel("MPC step time [ms] (median, band to p90)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title(name)
    fig.tight_layout()
    with atomic_path(out / f"{name}.png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"wrote {out / name}.csv and .png")


def run_sweep(name: str, column: str, values, make_problem, extra: str = "val_loss") -> None:
    """The shared main of the one-axis scaling scripts: parse --problem/--results-dir/--episodes/
    --modes, then for each value solve ``make_problem(base, value)`` in one process and print
    its rows (``extra``: "val_loss" or "iterations", the column before the ratio)."""
    import argparse

    from snocp.problem import load_problem
    from snocp.runs.solve import solve

    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="problems/arm_reach.yaml")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument(
        "--modes",
        type=modes_arg,
        default=modes_arg(DEFAULT_MODES),
        help=f"comma-separated modes, structured first (default {DEFAULT_MODES})",
    )
    ap.add_argument(
        "--values",
        type=lambda t: tuple(int(v) for v in t.split(",")),
        default=tuple(values),
        help=f"comma-separated {column} values (default {','.join(map(str, values))})",
    )
    args = ap.parse_args()
    values = args.values
    base = load_problem(args.problem)
    print_header([column], "iterations median" if extra == "iterations" else "val loss")
    points = []
    for v in values:
        res = solve(
            make_problem(base, v), args.results_dir, episodes=args.episodes, progress=False, workers=1, modes=args.modes
        )
        points += [(v, row) for row in print_mode_rows([v], res, extra=extra)]
    save_sweep(name, column, points, args.results_dir)
