"""snocp compare: all seven modes on the same episodes; numbers independent of the worker count."""

from __future__ import annotations

import csv

import numpy as np

from snocp.compare import compare
from snocp.config import load_problem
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
        "ipopt_iterations_median",
        "failures",
    } <= set(rows[0])
    assert all(0 < float(r["step_time_ms_mean"]) < float("inf") for r in rows)
    for f in ("compare.md", "compare_distributions.png", "compare_states.png"):
        assert (results / problem.name / "latest-compare" / f).exists()
    oracle = next(r for r in one if r["mode"] == "oracle")
    assert oracle["fallback_steps"] == 0 and np.isfinite(oracle["final_error_median"])


def test_ray_pool_gives_the_same_numbers(small_arm, tmp_path):
    """--ray local: the same jobs on a local Ray cluster; identical non-timing results."""
    import pytest

    pytest.importorskip("ray")
    _, _, results = small_arm
    cfg = small_arm_config()
    cfg["evaluation"].update(episodes=2, steps=5)
    problem = load_problem(write_problem(tmp_path / "arm_small.yaml", cfg))
    modes = ("structured", "autodiff")
    local, _ = compare(problem, results, workers=1, modes=modes, progress=False)
    on_ray, _ = compare(problem, results, workers=2, modes=modes, progress=False, ray_address="local")
    for a, b in zip(local, on_ray):
        for k in ("success_rate", "final_error_median", "closed_loop_cost_median", "failures"):
            assert a[k] == b[k], (a["mode"], k)
