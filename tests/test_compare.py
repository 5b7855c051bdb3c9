"""snocp compare: all seven modes on the same episodes; numbers independent of the worker count."""

from __future__ import annotations

import csv
import sys

import numpy as np
import pytest

from snocp.problem import load_problem
from snocp.runs.compare import compare
from tests.conftest import small_arm_config, write_problem


def test_compare_rows_files_and_worker_independence(small_arm, tmp_path):
    _, _, results = small_arm
    cfg = small_arm_config()
    cfg["evaluation"].update(episodes=2, steps=6)
    cfg["mppi"] = {"num_samples": 64, "horizon": 8}
    problem = load_problem(write_problem(tmp_path / "arm_small.yaml", cfg))
    modes = ("structured", "autodiff_sqp", "fd_sqp", "autodiff", "fd", "oracle", "mppi")
    one, info = compare(problem, results, workers=1, modes=modes, progress=False)
    text_one = (results / problem.name / "latest-compare" / "compare.csv").read_text()
    two, _ = compare(problem, results, workers=2, modes=modes, progress=False)
    assert [r["mode"] for r in one] == list(modes)
    timing = {
        "step_time_ms_median",
        "step_time_ms_p90",
        "step_time_ms_mean",
        "solver_time_ms_median",
        "step_time_ratio_to_structured",
    }
    for a, b in zip(one, two):
        for k in a:
            if k not in timing:
                assert (a[k] == b[k]) or (isinstance(a[k], float) and np.isnan(a[k]) and np.isnan(b[k])), (a["mode"], k)
    rows = list(csv.DictReader(text_one.splitlines()))
    assert {
        "mode",
        "success_rate",
        "final_error_median",
        "closed_loop_cost_median",
        "step_time_ms_median",
        "step_time_ms_p90",
        "solver_iterations_median",
        "failures",
    } <= set(rows[0])
    assert all(0 < float(r["step_time_ms_mean"]) < float("inf") for r in rows)
    for f in ("compare.md", "compare_distributions.png", "compare_states.png"):
        assert (results / problem.name / "latest-compare" / f).exists()
    oracle = next(r for r in one if r["mode"] == "oracle")
    assert oracle["fallback_steps"] == 0 and np.isfinite(oracle["final_error_median"])


@pytest.mark.parametrize("command", ["solve", "compare", "train", "sweep"])
def test_ray_option_without_ray_is_one_line(command, tmp_path, monkeypatch, capsys):
    """--ray where Ray is not installed: one line naming the extra, before any work (the Ray runs
    themselves: tests/test_ray.py)."""
    from snocp.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray: ImportError
    assert main([command, str(tmp_path / "none.yaml"), "--ray", "local"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["--ray: Ray is not installed; pip install 'snocp[ray]' (or run on local processes: --workers)"]


def test_casadis_blas_runs_at_one_thread_in_every_process():
    """Episodes give the same figures on any worker count only if every process sums in the same
    order: CasADi's BLAS (loaded by the first IPOPT, HPIPM or batched network call; in the parent
    the problem file's IPOPT check loads it) must start at one thread in the parent as in the
    workers. With two threads in the parent, the 10-link chain's episodes differed from the
    workers' at the ninth digit, and one of 100 held-out episodes ended elsewhere."""
    import subprocess
    import sys

    code = (
        "import os; os.environ.pop('OPENBLAS_NUM_THREADS', None); import snocp, sys; "
        "print(os.environ.get('OPENBLAS_NUM_THREADS'), 'numpy' in sys.modules, 'casadi' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "True", "False"]  # set before CasADi loads; numpy's own BLAS loaded first, untouched
