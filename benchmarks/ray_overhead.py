"""What running on Ray costs on one machine: the wall time of ``snocp solve`` with the model cached,
on the local pool (``--workers 2``) against ``--ray local`` (a cluster started by the command, the
same two workers), and the wall time of the evaluation episodes alone (``evaluate``, its pool's
start included) on 1 and 2 workers of each; the median of ``--repeats`` runs, and whether every
run gave the same episodes (success, steps, final error, cost, iterations).

    python benchmarks/ray_overhead.py [PROBLEM] --results-dir results [--repeats 3] [--episodes N]

The model, its rounds and exports come from ``<results-dir>/cache`` (built first if missing: with
``--force``-free runs nothing is retrained when they are there). The runs' folders go to a
temporary results folder whose ``cache`` links to that one, so the benchmark adds no run folders.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from snocp.problem import load_problem
from snocp.runs.pipeline import build
from snocp.runs.workers import connect_ray, evaluate


def _solve_seconds(problem: str, results: Path, extra: list[str], repeats: int) -> list[float]:
    """Wall seconds of the whole ``snocp solve`` command (start, imports, cache, episodes, files)."""
    out = []
    for _ in range(repeats):
        t0 = time.monotonic()
        cmd = [sys.executable, "-m", "snocp.cli", "solve", problem, "--results-dir", str(results), "--quiet", *extra]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        out.append(time.monotonic() - t0)
    return out


def _figures(results: dict) -> dict:
    return {
        m: [(e.success, len(e.U), e.final_error, e.cost, sum(r.iterations for r in e.records)) for e in eps]
        for m, eps in results.items()
    }


def _evaluate_seconds(problem, artifacts, episodes, workers: int, ray: str | None, repeats: int, seen: list):
    """Wall seconds of ``evaluate`` (the pool started and stopped each time); each run's figures to
    ``seen``, labelled."""
    out = []
    for _ in range(repeats):
        t0 = time.monotonic()
        res = evaluate(
            problem, artifacts, problem.evaluation.modes, episodes, workers=workers, progress=False, ray_address=ray
        )
        out.append(time.monotonic() - t0)
        seen.append((f"{workers} worker(s){' on Ray' if ray else ''}", _figures(res)))
    return out


def _row(what: str, seconds: list[float]) -> str:
    spread = f" ({min(seconds):.1f} - {max(seconds):.1f})" if len(seconds) > 1 else ""
    return f"| {what} | {statistics.median(seconds):.1f}{spread} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default="problems/chain8_reach.yaml")
    ap.add_argument("--results-dir", default="results", help="where the cached artifacts are (its cache/)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each figure (the median is printed)")
    ap.add_argument("--episodes", type=int, help="evaluation episodes (default: the problem's)")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    cache = (Path(args.results_dir) / "cache").resolve()
    artifacts = build(problem, args.results_dir, progress=False)  # cached: read; else built once
    episodes = args.episodes or problem.evaluation.episodes
    rows, seen, n = [], [], ["--episodes", str(episodes)]
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "cache").symlink_to(cache, target_is_directory=True)
        for label, extra in (
            ("snocp solve --workers 2 (local pool)", ["--workers", "2"]),
            ("snocp solve --workers 2 --ray local (its own cluster)", ["--workers", "2", "--ray", "local"]),
        ):
            rows.append(_row(label, _solve_seconds(args.problem, Path(tmp), [*extra, *n], args.repeats)))
    start = None
    for label, workers, ray in (
        ("evaluate, 1 worker (this process)", 1, None),
        ("evaluate, 2 workers (local pool)", 2, None),
        ("evaluate, 1 worker on Ray (local)", 1, "local"),
        ("evaluate, 2 workers on Ray (local)", 2, "local"),
    ):
        if ray and start is None:  # the cluster once, before the Ray runs (its start timed apart)
            t0 = time.monotonic()
            connect_ray(ray)
            start = time.monotonic() - t0
        seconds = _evaluate_seconds(problem, artifacts, episodes, workers, ray, args.repeats, seen)
        rows.append(_row(label, seconds))
    modes = ",".join(problem.evaluation.modes)
    print(
        f"{problem.name}: {episodes} episodes x {len(problem.evaluation.modes)} modes ({modes}), "
        f"median of {args.repeats} run(s) (min - max); starting the local Ray cluster: {start or 0:.1f} s"
    )
    print("| run | wall s |\n|---|---|")
    print("\n".join(rows))
    differ = sorted({label for label, f in seen if f != seen[0][1]})
    print(f"the same episodes in every evaluate run: {'yes' if not differ else 'NO: ' + ', '.join(differ)}")


if __name__ == "__main__":
    main()
