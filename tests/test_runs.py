"""Runs do not mix: each command writes its own run folder, records what produced it, and moves
the ``latest`` pointers only when complete; progress in a log is a line now and then."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from snocp.runs.solve import solve
from tests.conftest import ROOT


def test_each_solve_is_its_own_run_with_its_overrides(small_arm, tmp_path):
    problem, _, results = small_arm
    import shutil

    r = tmp_path / "r"
    shutil.copytree(results / "cache", r / "cache")  # the trained model, reused
    a = solve(problem, r, episodes=1, modes=("structured",), progress=False)
    b = solve(problem, r, episodes=2, goal=[0.5, -0.5], modes=("structured", "autodiff"), progress=False)
    assert a["results_dir"] != b["results_dir"]
    runs = sorted(p.name for p in (r / problem.name / "runs").iterdir())
    assert len(runs) == 2 and all(n.endswith("-solve") or n.endswith("-solve-2") for n in runs)
    latest = (r / problem.name / "latest").resolve()
    assert latest == (r / problem.name / "latest-solve").resolve() and str(latest).endswith(
        b["results_dir"].split("/")[-1]
    )
    first = json.loads((r / problem.name / "runs" / runs[0] / "metrics.json").read_text())
    second = json.loads((latest / "metrics.json").read_text())
    assert list(first["modes"]) == ["structured"] and first["run"]["overrides"]["episodes"] == 1
    assert second["run"]["overrides"] == {
        "goal": [0.5, -0.5],
        "episodes": 2,
        "modes": ["structured", "autodiff"],
        "workers": 1,
    }
    assert second["run"]["cache"]["reused"] == ["data", "model", "export"]
    assert second["run"]["problem_hash"] == first["run"]["problem_hash"] and second["run"]["versions"]["casadi"]
    assert not (r / problem.name / "runs" / runs[0] / "states_autodiff.png").exists()  # nothing mixed in
    header = next(csv.reader((latest / "steps.csv").open()))
    assert header[: 3 + 4 + 2] == [
        "mode",
        "episode",
        "step",
        "theta1 [rad]",
        "theta1_dot [rad/s]",
        "theta2 [rad]",
        "theta2_dot [rad/s]",
        "tau1 [N m]",
        "tau2 [N m]",
    ]


def test_an_interrupted_run_leaves_no_finished_folder(small_arm, tmp_path, monkeypatch):
    problem, _, results = small_arm
    import shutil

    from snocp.runs import report

    r = tmp_path / "r"
    shutil.copytree(results / "cache", r / "cache")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write", boom)
    with pytest.raises(KeyboardInterrupt):
        solve(problem, r, episodes=1, modes=("structured",), progress=False)
    assert list((r / problem.name / "runs").iterdir()) == [] and not (r / problem.name / "latest").exists()


def test_log_progress_is_lines_not_redraws(monkeypatch, capsys):
    from snocp.util import progress

    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    bar = progress.bar(range(5), desc="collect", unit="traj")
    bar.interval = 0.0
    assert list(bar) == [0, 1, 2, 3, 4]
    bar.close()
    err = capsys.readouterr().err
    assert "\r" not in err and err.splitlines()[0].startswith("collect: 1/5 traj (20 %)")
    assert err.splitlines()[-1].startswith("collect: 5/5 traj (100 %)")


def test_cli_help_lines_and_version():
    out = subprocess.run([sys.executable, "-m", "snocp.cli"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 2 and "solve" in out.stdout and "train" in out.stdout and "analyze" in out.stdout
    v = subprocess.run([sys.executable, "-m", "snocp.cli", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert v.returncode == 0 and v.stdout.startswith("snocp ")
    from snocp.cli import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sub in subs.choices.items():
        for action in sub._actions:
            assert action.help, f"snocp {name} {action.dest}: no help line"
    bad = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", "problems/arm_reach.yaml", "--modes", "structred,autodif"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert bad.returncode == 2 and "'structred': did you mean 'structured'?" in bad.stderr
    assert "'autodif': did you mean 'autodiff'?" in bad.stderr and "Traceback" not in bad.stderr


def test_ctrl_c_during_the_episodes_stops_at_once_without_casadi_warning(small_arm, tmp_path):
    import shutil
    import signal
    import time

    from tests.conftest import small_arm_config, write_problem

    problem, _, results = small_arm
    r = tmp_path / "r"
    shutil.copytree(results / "cache", r / "cache")
    cfg = small_arm_config()
    cfg["evaluation"].update(episodes=50, steps=60)  # long enough to interrupt
    path = write_problem(tmp_path / "arm_small.yaml", cfg)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "snocp.cli",
            "solve",
            str(path),
            "--results-dir",
            str(r),
            "--workers",
            "1",
            "--modes",
            "autodiff",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(12)  # startup, cache check, into the episodes
    assert p.poll() is None, p.communicate()
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130 and time.monotonic() - t0 < 5, err
    assert "KeyboardInterruptException" not in err and "Traceback" not in err, err
    assert "interrupted" in err
    assert not (r / cfg["name"] / "runs").exists() or not list((r / cfg["name"] / "runs").iterdir())


def test_every_command_says_what_it_reused_and_compare_prints_an_aligned_table(small_arm, tmp_path):
    """train, export and compare print the cache line as solve does, PyBullet's
    banner never shows (main process and workers), and compare's printed table has its columns
    aligned (every row as wide as the header, one separator line)."""
    import shutil

    problem, _, results = small_arm
    r = tmp_path / "r"
    shutil.copytree(results / "cache", r / "cache")

    def snocp(*args):
        out = subprocess.run(
            [sys.executable, "-m", "snocp.cli", *args, str(problem.path), "--results-dir", str(r), "--quiet"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert "pybullet build time" not in out.stdout + out.stderr  # PyBullet's banner muted, workers too
        return out.stdout.splitlines()

    for command in ("train", "export"):
        assert "cache: reused data, model, export; built nothing" in snocp(command)
    lines = snocp("compare", "--episodes", "1", "--workers", "2", "--modes", "structured,autodiff_sqp")
    assert "cache: reused data, model, export; built nothing" in lines
    start = next(i for i, line in enumerate(lines) if line.startswith("mode"))
    head, sep, *body = lines[start : start + 4]
    assert set(sep.replace(" ", "")) == {"-"} and [b.split()[0] for b in body] == ["structured", "autodiff_sqp"]
    assert all(len(row) <= len(sep) for row in body)
    # each column starts where its header does
    cols = [i for i, c in enumerate(sep) if c == "-" and (i == 0 or sep[i - 1] == " ")]
    assert all(row[c - 1] == " " for row in body for c in cols[1:])


def test_workers_start_the_slowest_mode_first_so_fast_episodes_fill_the_end():
    from snocp.runs.workers import next_job

    jobs = [(m, i) for i in range(3) for m in ("structured", "autodiff", "fd")]
    assert jobs[next_job(jobs, {})] == ("structured", 0)  # nothing measured: in order
    cost = {"structured": [0.05]}
    assert jobs[next_job(jobs, cost)] == ("autodiff", 0)  # an unmeasured mode before a measured one
    cost = {"structured": [0.05, 0.04], "autodiff": [1.3], "fd": [9.0, 11.0]}
    order = []
    pending = list(jobs)
    while pending:
        order.append(pending.pop(next_job(pending, cost)))
    assert [m for m, _ in order] == ["fd"] * 3 + ["autodiff"] * 3 + ["structured"] * 3
    assert [i for m, i in order if m == "fd"] == [0, 1, 2]  # within a mode, in order
