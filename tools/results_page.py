"""Write docs/results.md, the one page that holds snocp's measured figures.

    python tools/results_page.py --run            # run the measurements below, then write the page
    python tools/results_page.py                  # write the page from the run folders already there
    python tools/results_page.py --run --cold-dir /tmp/snocp-cold --tests

The page is generated from what `snocp solve` and `snocp compare` wrote into the results folder
(`<results>/<name>/latest-solve/metrics.json`, `<results>/arm_reach/latest-compare/compare.json`),
so every figure on it names the command that reproduces it. `--run` runs those commands first, one
after the other and with `--workers 1` (one episode at a time, the cleanest timings):

    snocp solve problems/arm_reach.yaml --workers 1
    snocp solve problems/cartpole_swingup.yaml --workers 1
    snocp solve problems/mountain_car.yaml --workers 1
    snocp compare problems/arm_reach.yaml --workers 1
    python benchmarks/solvers.py problems/arm_reach.yaml --episodes 10
    python benchmarks/derivatives.py problems/arm_reach.yaml

`--cold-dir DIR` also times the same solves from an empty cache in DIR (data collection, training
and export included; run when DIR does not exist or with `--run`, else read from DIR's run folders).
`--tests` times `python -m pytest -q -n auto`. Timings that the page does not re-measure (the test suite,
the cold runs) are kept in `<results>/results_page.json` between runs, with their date. The seed
sweeps' table is read from `<results>/sweeps/*.json` (`snocp sweep`). The N-link chains'
own-file figures are carried in CARRIED below with the date and command that produced them.
Other pages link docs/results.md instead of restating its numbers; tests/test_docs.py checks that.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ("arm_reach", "cartpole_swingup", "mountain_car", "double_pendulum_balance")
COMPARE = "arm_reach"
# Benchmarks whose printed table goes onto the page as it is (kept in results_page.json).
BENCHMARKS = {
    "solvers": (
        "Solver backends on the arm",
        ["benchmarks/solvers.py", "problems/arm_reach.yaml", "--episodes", "10"],
        "The SQP modes' LTV QPs in IPOPT and in HPIPM (`structured.qp_solver`), the nonlinear NLP in "
        "IPOPT and in fatrop (`ocp.solver`), the same episodes for every row, one process.",
    ),
    "derivatives": (
        "Derivative cost on the arm",
        ["benchmarks/derivatives.py", "problems/arm_reach.yaml"],
        "One call of the network and of each Jacobian (per call, and mapped over the horizon's "
        "30 nodes), interleaved batches in one process, every call on a CasADi function buffer; "
        "the ratio is to f alone.",
    ),
    "chain_scaling": (
        "The structured step against the state dimension",
        ["benchmarks/chain_scaling.py", "--step-time"],
        "The N-link chain's structured MPC step (state 2N, control N) on an untrained network of the "
        "10-link file's width, in closed loop on that network from the episodes' starts to their goals "
        "(no training, no plant: the step's cost alone), with the power law fitted on the medians.",
    ),
}


def sh(*args: str) -> str:
    return subprocess.run(args, cwd=ROOT, capture_output=True, text=True, check=False).stdout.strip()


def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        model = platform.processor() or model
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return (
        f"{os.cpu_count()} cores, {model}, {platform.system()} {platform.machine()}; "
        f"load average {load} when the page was written"
    )


def commit() -> str:
    head = sh("git", "rev-parse", "--short", "HEAD") or "unknown"
    dirty = sh("git", "status", "--porcelain", "--untracked-files=no")
    return f"{head} (with uncommitted changes)" if dirty else head


def timed(cmd: list[str], capture: bool = False) -> float | tuple[float, str]:
    print("$", " ".join(cmd), flush=True)
    t = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, check=False, text=True, stdout=subprocess.PIPE if capture else None)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)}: exit status {p.returncode}")
    return (time.perf_counter() - t, p.stdout) if capture else time.perf_counter() - t


def wall_seconds(run_dir: Path, record: dict) -> float | None:
    """From the run's start (metrics' run.started) to its metrics file being written."""
    try:
        start = datetime.strptime(record["run"]["started"], "%Y-%m-%dT%H:%M:%S%z").timestamp()
    except (KeyError, ValueError):
        return None
    return max(0.0, run_dir.stat().st_mtime - start)


def load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "n/a"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def minutes(s: float | None) -> str:
    if s is None:
        return "n/a"
    return f"{s:.0f} s" if s < 90 else f"{int(s // 60)} min {s % 60:02.0f} s"


def successes(m: dict) -> str:
    n = m["episodes"]
    return f"{round(m['success_rate'] * n)}/{n}"


# Figures this script does not re-measure: each with its date, the commit it was measured at and
# the command that reproduces it.
CARRIED = {
    "chains": {
        "date": "2026-12-24",
        "commit": "4bbf1e7",
        "text": """\
The N-link chains take 10 to 30 minutes each to train from an empty cache, so their figures are
not re-run by this script: each file's own 10 episodes (`evaluation.seed: 1`) were measured on
2026-12-24 at commit 4bbf1e7 (the 6- and 8-link files' rounds with `select: monotone`), on the
same 2-core machine type; the held-out episodes are the seed sweeps' table above (seed 5000, 100
episodes). The 6- and 8-link files' empty-cache times are those measured at version 0.18.0
(commit 75a7326; the selection set adds one batch of 20 short episodes per round), the 10-link
file's on 2026-12-24 at commit 5cbf12c (random data 1.2 min, the three members side by side
about 18 min, its 10 episodes in both modes half a minute). The 10-link file's own episodes with
its rate weights and approach path, on that same model (the `ocp` section is not in its hash), at
commit 7a909fe: 9/10 in both modes (8/10 in both before); the sweeps above also hold its seed
11000, which was not used to choose those settings. The 8-link file deploys the same rate weights
and approach path while its rounds run its old controller (`data.aggregation.controller`), so
its model is unchanged: its own episodes at commit 7e42ca3, 10/10 in both modes (as before); the
sweeps above also hold its seed 13000, run once after the change.

```bash
snocp solve problems/chain6_reach.yaml --workers 1
snocp solve problems/chain8_reach.yaml --workers 1
snocp solve problems/chain10_reach.yaml --workers 1
snocp sweep --check chain6_reach chain8_reach chain10_reach
```

| problem | state | file | from an empty cache |
|---|---|---|---|
| `chain6_reach.yaml` | 12 | 10/10 | about 10.5 min |
| `chain8_reach.yaml` | 16 | 10/10 | 20-28 min |
| `chain10_reach.yaml` | 20 | 9/10 | 19.8 min |

On the 10-link chain's exact equations (2026-12-24, model `2a8ab47de3cf`, the first 40 episodes
of each seed) the file's controller, the structured SQP on the chain's true one-step map
(`oracle_sqp`, about 18 s an episode on one core), reaches 34/40 on each of the seeds 9000 and
11000, where it reaches 32/40 on each on the learned model; 11 of the learned model's 16 misses
are misses on the exact equations too. On seed 9000 neither a longer horizon (`ocp.horizon: 45`:
33/40) nor a plan of each episode tracked with its controls (`ocp.plan: {track_controls: true}`,
no approach path: 34/40) lifts it with exact predictions; episodes 14, 19, 34 and 35 are missed by
all three. On the learned model that plan gives 34/40 on seed 9000 and 30/40 on seed 11000.

```bash
for s in 9000 11000; do
  snocp sweep problems/chain10_reach.yaml --seed $s --episodes 40 --modes structured,oracle_sqp --workers 1
done
snocp sweep problems/chain10_reach.yaml --seed 9000 --episodes 40 --modes oracle_sqp --workers 1 --set ocp.horizon=45
snocp sweep problems/chain10_reach.yaml --seed 9000 --episodes 40 --modes oracle_sqp,structured --workers 1 \\
    --set ocp.approach_time=null --set 'ocp.plan={track_controls: true}'
```

The `oracle` mode solves the file's OCP with IPOPT on those equations instead; on the 10-link
chain it is too slow for a sweep (no episode of 20 finished in 13 min on 2 workers). The road to
these settings, and how to rerun them: [the 10-link chain study](studies/chain-n10.md); the
rounds' selection: [which model the rounds hand on](studies/aggregation-selection.md). The
structured step against N is the benchmark table above.""",
    },
}


def sweep_table(results: Path) -> list[str]:
    """The seed sweeps of the shipped problem files (``snocp sweep``, no ``--set``) that
    ran on the files as they are now (the same problem hash), newest first per problem."""
    from snocp.problem import load_problem

    sections = ("env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")
    current = {}
    for path in sorted((ROOT / "problems").glob("*.yaml")):
        problem = load_problem(path, resolve=False)
        current[problem.name] = problem.section_hash(*sections)
    rows = []
    for path in sorted((results / "sweeps").glob("*.json")):
        r = load(path)
        run = (r or {}).get("run")
        if not run or r.get("settings") or r.get("eval_settings") or current.get(r["name"]) != run["problem_hash"]:
            continue  # a variant, or a sweep of an earlier version of the file
        for mode, s in r["modes"].items():
            rows.append((r["name"], mode, r["seed"], s, r["model"], run["started"][:10]))
    lines = [
        "| problem | mode | seed x episodes | success | mean env return (min) | final error median (p90) | "
        "step ms median | model | date |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, mode, seed, s, model, date in sorted(rows, key=lambda t: (t[0], t[1], -t[3]["episodes"])):
        lines.append(
            f"| {name} | {mode} | {seed} x {s['episodes']} | {s['successes']}/{s['episodes']} | "
            f"{s['mean_env_return']:.2f} ({s['env_return_min']:.2f}) | {s['final_error_median']:.4f} "
            f"({s['final_error_p90']:.4f}) | {s['step_ms_median']:.2f} | {model} | {date} |"
        )
    return lines if rows else ["(no sweep of the current files yet: `snocp sweep --check`)"]


def solve_table(results: Path) -> tuple[list[str], dict]:
    lines = [
        "| problem | mode | success | final error median | step ms median | step ms p90 | solver ms median | "
        "fallback steps | mean env return |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    stamps = {}
    for name in PROBLEMS:
        run = results / name / "latest-solve"
        rec = load(run / "metrics.json")
        if rec is None:
            lines.append(f"| {name} | not run | | | | | | | |")
            continue
        stamps[name] = rec["run"]
        for mode, m in rec["modes"].items():
            st, so = m["step_time_ms"], m["solver_time_ms"]
            lines.append(
                f"| {name} | {mode} | {successes(m)} | {fmt(m['final_error']['median'])} | "
                f"{st['median']:.2f} | {st['p90']:.2f} | {so['median']:.2f} | {m['fallback_steps']} | "
                f"{fmt(m.get('mean_env_return'), 4)} |"
            )
    return lines, stamps


def compare_table(results: Path) -> tuple[list[str], dict | None]:
    run = results / COMPARE / "latest-compare"
    rec = load(run / "compare.json")
    if rec is None or not (run / "compare.csv").is_file():
        return ["(not run: `snocp compare problems/arm_reach.yaml --workers 1`)"], None
    rows = list(csv.DictReader((run / "compare.csv").open()))
    cols = [
        "mode",
        "success_rate",
        "final_error_median",
        "closed_loop_cost_median",
        "step_time_ms_median",
        "step_time_ms_p90",
        "step_time_ms_mean",
        "solver_time_ms_median",
        "solver_iterations_median",
        "fallback_steps",
    ]
    lines = [
        "| mode | success | final error median | cost median | step ms median | step ms p90 | step ms mean | "
        "solver ms median | iterations median | fallback steps |",
        "|---" * len(cols) + "|",
    ]
    n = rec["modes"][rows[0]["mode"]]["episodes"] if rows else 0
    for r in rows:
        m = rec["modes"].get(r["mode"], {})
        cells = [r["mode"], successes(m) if m else r["success_rate"]]
        for c in cols[2:]:
            # (a compare.csv of snocp 0.18 or older names the solver iterations ipopt_iterations)
            v = r.get(c, r.get("ipopt_iterations_median", "") if c == "solver_iterations_median" else "")
            try:
                v = float(v)
                cells.append(f"{v:.2f}" if c.startswith(("step", "solver")) else fmt(v, 4))
            except ValueError:
                cells.append(v)
        lines.append("| " + " | ".join(cells) + " |")
    wall = wall_seconds(run / "compare.json", rec)
    rec["run"]["wall"] = wall
    rec["run"]["episodes"] = n
    return lines, rec["run"]


def stamp_line(run: dict) -> str:
    v = run.get("versions", {})
    return (
        f"snocp {v.get('snocp', '?')}, casadi {v.get('casadi', '?')}, torch {v.get('torch', '?')}, "
        f"started {run.get('started', '?')}"
    )


def write_page(results: Path, out: Path, state: dict) -> None:
    solve_lines, solve_stamps = solve_table(results)
    cmp_lines, cmp_run = compare_table(results)
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    version = next((r["versions"]["snocp"] for r in solve_stamps.values() if "versions" in r), "?")
    page = [
        "# Results",
        "",
        "<!-- Generated by tools/results_page.py: edit that script, not this page. -->",
        "",
        "Every figure of snocp's documentation is on this page, once; the other pages link here. "
        "It is written by `python tools/results_page.py` from the run folders that `snocp solve` and "
        "`snocp compare` write, and each table names the command that reproduces it. Timings depend "
        "on the machine and on what else runs on it: read ratios within one table, not across machines.",
        "",
        f"- **snocp version:** {version}",
        f"- **commit:** {commit()}",
        f"- **page written:** {now}",
        f"- **machine:** {machine()}",
        *([f"- **note:** {state['note']}"] if state.get("note") else []),
        "",
        "## The shipped problems, `snocp solve`",
        "",
        "Each problem file's own episodes and modes (`evaluation`), the model cached, one episode at a "
        'time. "step ms" is the wall time of one MPC step (the controller\'s whole call), "solver ms" '
        "the QP or NLP solve inside it; the run times are below.",
        "",
        "```bash",
        *[f"snocp solve problems/{p}.yaml --workers 1" for p in PROBLEMS],
        "```",
        "",
        *solve_lines,
        "",
        "Runs: " + "; ".join(f"{p}: {stamp_line(r)}" for p, r in solve_stamps.items()) + ".",
        "",
        "Success is judged on the plant's own state: the arm's joint angles within tolerance at the last "
        "step, the cart-pole held upright for the last second, the mountain car at the flag "
        "(gymnasium's own termination), the double pendulum upright with the cart in the middle for "
        'the last second; see [the pipeline](pipeline.md), "Evaluate". The double pendulum\'s model '
        "is the one its aggregation rounds selected (`data.aggregation`, [its page](double_pendulum_balance.md)).",
        "",
        "## Every mode on the arm, `snocp compare`",
        "",
        "```bash",
        "snocp compare problems/arm_reach.yaml --workers 1",
        "```",
        "",
        *cmp_lines,
        "",
    ]
    if cmp_run:
        page += [
            f"{cmp_run['episodes']} episodes per mode; the whole command took {minutes(cmp_run.get('wall'))} "
            f"({stamp_line(cmp_run)}). The modes are described in [the pipeline](pipeline.md).",
            "",
        ]
    for key, (title, cmd, what) in BENCHMARKS.items():
        b = state.get(key)
        page += [f"## {title}", "", "```bash", "python " + " ".join(cmd), "```", "", what, ""]
        if b:
            page += [
                "```",
                b["output"].rstrip(),
                "```",
                "",
                f"(measured {b['date']} at commit {b['commit']}; the command took {minutes(b['seconds'])}.)",
                "",
            ]
        else:
            page += ["(not run yet: `python tools/results_page.py --backends`)", ""]
    page += [
        "## Run times",
        "",
        'Wall time of the whole command. "cached" reuses the data, model and export of an earlier run '
        '(the table above); "empty cache" collects the data, trains and exports first.',
        "",
        "| command | cached | empty cache |",
        "|---|---|---|",
    ]
    cold = state.get("cold", {})
    for p in PROBLEMS:
        rec = load(results / p / "latest-solve" / "metrics.json")
        w = wall_seconds(results / p / "latest-solve" / "metrics.json", rec) if rec else None
        page.append(f"| `snocp solve problems/{p}.yaml --workers 1` | {minutes(w)} | {minutes(cold.get(p))} |")
    if cmp_run:
        page.append(f"| `snocp compare problems/{COMPARE}.yaml --workers 1` | {minutes(cmp_run.get('wall'))} | |")
    tests = state.get("tests")
    if tests:
        page.append(f"| `python -m pytest -q -n auto` (the test suite) | {minutes(tests['seconds'])} | |")
    page.append("")
    notes = []
    if cold:
        notes.append(
            f"empty-cache runs measured {state.get('cold_date', '?')} with "
            "`snocp solve problems/NAME.yaml --workers 1 --results-dir DIR` into an empty DIR"
        )
    if tests:
        notes.append(f"the test suite measured {tests['date']} at commit {tests['commit']}: {tests.get('summary', '')}")
    if notes:
        page += ["(" + "; ".join(notes) + ".)", ""]
    page += [
        "## Held-out seeds: the seed sweeps",
        "",
        "Each shipped problem's modes on episodes the file was not tuned on (their floors: "
        "`benchmarks/floors.yaml`; the command and the mountain car's regression: [seed sweeps](seed-sweeps.md)). "
        "The chains sweep the structured mode only.",
        "",
        "```bash",
        "snocp sweep --check          # every problem of benchmarks/floors.yaml, with its seed",
        "```",
        "",
        *sweep_table(results),
        "",
        "## High-dimensional systems: the N-link chains",
        "",
        CARRIED["chains"]["text"],
        "",
    ]
    out.write_text("\n".join(page))
    print(f"wrote {out.relative_to(ROOT) if out.is_relative_to(ROOT) else out}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", action="store_true", help="run the solves and the compare first")
    ap.add_argument("--cold-dir", metavar="DIR", help="also time each solve from an empty cache in DIR")
    ap.add_argument("--backends", action="store_true", help="run the solver and derivative benchmarks")
    ap.add_argument("--tests", action="store_true", help="also time the test suite (python -m pytest -q -n auto)")
    ap.add_argument("--note", help="a line about the measurement conditions, kept for later runs ('' clears it)")
    ap.add_argument("--results-dir", default="results", help="the results folder to read (default: results)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results.md"))
    a = ap.parse_args(argv)
    results = (ROOT / a.results_dir).resolve()
    state_path = results / "results_page.json"
    state = load(state_path) or {}
    snocp = [sys.executable, "-m", "snocp.cli"]
    if a.run:
        for p in PROBLEMS:
            timed([*snocp, "solve", f"problems/{p}.yaml", "--workers", "1", "--results-dir", str(results), "--quiet"])
        timed(
            [*snocp, "compare", f"problems/{COMPARE}.yaml", "--workers", "1", "--results-dir", str(results), "--quiet"]
        )
    if a.run or a.backends:
        for key, (_, cmd, _) in BENCHMARKS.items():
            seconds, output = timed([sys.executable, *cmd, "--results-dir", str(results)], capture=True)
            state[key] = {
                "output": output,
                "seconds": seconds,
                "commit": commit(),
                "date": datetime.now(timezone.utc).strftime("%Y-%m-%d"),
            }
    if a.cold_dir:
        cold = Path(a.cold_dir)
        if a.run or not cold.exists():
            for p in PROBLEMS:
                timed([*snocp, "solve", f"problems/{p}.yaml", "--workers", "1", "--results-dir", str(cold), "--quiet"])
        state["cold"], state["cold_date"] = {}, None
        for p in PROBLEMS:  # the wall time each run recorded
            rec = load(cold / p / "latest-solve" / "metrics.json")
            if rec and rec["run"]["cache"]["built"]:
                state["cold"][p] = wall_seconds(cold / p / "latest-solve" / "metrics.json", rec)
                state["cold_date"] = rec["run"]["started"][:10]
    if a.tests:
        print("$ python -m pytest -q -n auto", flush=True)
        t = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-n", "auto", "-p", "no:cacheprovider"],
            cwd=ROOT,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            check=False,
        )
        print(p.stdout[-3000:])
        summary = next((line.strip("= ") for line in reversed(p.stdout.splitlines()) if " in " in line), "")
        state["tests"] = {
            "seconds": time.perf_counter() - t,
            "commit": commit(),
            "summary": summary,
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d"),
        }
    if a.note is not None:
        state["note"] = a.note
    results.mkdir(parents=True, exist_ok=True)
    state_path.write_text(json.dumps(state, indent=1))
    write_page(results, Path(a.out), state)


if __name__ == "__main__":
    main()
