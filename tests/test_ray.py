"""``--ray`` / ``ray_address``: the same jobs on a local Ray cluster give the local run's figures
(solve's episodes, compare's table, an aggregation round's episodes, the members' fits), and a
job whose worker dies runs again. One cluster for the module (starting Ray takes seconds).

Run by default where Ray is installed (``SNOCP_SKIP_RAY_TESTS=1`` skips them). No test may
``ray.cancel`` a finished task: Ray ends the driver (here pytest itself: exit 1, no summary, its
message lost in pytest's capture) where such a cancel lands while it still handles the task's reply
(RAY_CHECK "Tried to complete task that was not pending", ray-project/ray#54798)."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from snocp.data import dataset as dataset_mod
from snocp.model import members as members_mod
from snocp.problem import load_problem
from snocp.runs import aggregate
from snocp.runs import solve as solve_mod
from snocp.runs.compare import compare
from snocp.runs.pipeline import build
from snocp.runs.workers import Workers
from tests.conftest import small_arm_config, write_problem

ray = pytest.importorskip("ray")
if os.environ.get("SNOCP_SKIP_RAY_TESTS") == "1":
    pytest.skip("SNOCP_SKIP_RAY_TESTS=1", allow_module_level=True)


@pytest.fixture(scope="module")
def cluster():
    """A new local cluster of two CPUs, which ``ray_address="local"`` then uses (a cluster an
    earlier test left running in this process is stopped first; never one ``ray start`` or
    RAY_ADDRESS names)."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    yield "local"
    ray.shutdown()


@pytest.fixture(autouse=True)
def cancels(monkeypatch):
    """The test's ``ray.cancel`` calls, each (its task, whether it had finished). One of a finished
    task is recorded, not passed on to Ray (which could end this process, see above), and fails
    the test."""
    seen: list[tuple[str, bool]] = []
    real = ray.cancel

    def cancel(ref, **kwargs):
        finished = bool(ray.wait([ref], timeout=0)[0])
        seen.append((ref.task_id().hex(), finished))
        if not finished:
            real(ref, **kwargs)

    monkeypatch.setattr(ray, "cancel", cancel)
    yield seen
    assert not [t for t, finished in seen if finished], f"ray.cancel of finished tasks: {seen}"


def _figures(results: dict) -> dict:
    """Each episode's success, steps, final error, closed-loop cost and solver iterations."""
    return {
        m: [(e.index, e.success, len(e.U), e.final_error, e.cost, sum(r.iterations for r in e.records)) for e in eps]
        for m, eps in results.items()
    }


def test_solve_on_ray_gives_the_local_episodes(small_arm, tmp_path, monkeypatch, cluster):
    _, _, results = small_arm
    cfg = small_arm_config()
    cfg["evaluation"].update(episodes=2, steps=8)
    problem = load_problem(write_problem(tmp_path / "arm_small.yaml", cfg))
    seen = []

    def spy(*args, **kwargs):
        seen.append(real(*args, **kwargs))
        return seen[-1]

    real = solve_mod.evaluate
    monkeypatch.setattr(solve_mod, "evaluate", spy)
    modes = ("structured", "autodiff")
    local = solve_mod.solve(problem, results, modes=modes, progress=False, workers=1)
    on_ray = solve_mod.solve(problem, results, modes=modes, progress=False, workers=2, ray_address=cluster)
    assert _figures(seen[0]) == _figures(seen[1])
    assert on_ray["run"]["overrides"]["ray"] == cluster and "ray" not in local["run"]["overrides"]
    for m in modes:
        assert local["modes"][m]["success_rate"] == on_ray["modes"][m]["success_rate"]


def test_compare_on_ray_gives_the_same_table(small_arm, tmp_path, cluster):
    _, _, results = small_arm
    cfg = small_arm_config()
    cfg["evaluation"].update(episodes=2, steps=5)
    problem = load_problem(write_problem(tmp_path / "arm_small.yaml", cfg))
    modes = ("structured", "autodiff")
    local, _ = compare(problem, results, workers=1, modes=modes, progress=False)
    on_ray, info = compare(problem, results, workers=2, modes=modes, progress=False, ray_address=cluster)
    assert info["overrides"]["ray"] == cluster
    for a, b in zip(local, on_ray):
        for k in ("success_rate", "final_error_median", "closed_loop_cost_median", "failures"):
            assert a[k] == b[k], (a["mode"], k)


def test_an_aggregation_rounds_episodes_on_ray_equal_the_local_ones(small_arm, tmp_path, cluster):
    _, first, _ = small_arm
    cfg = small_arm_config()
    cfg["data"]["aggregation"] = {"rounds": 1, "episodes": 3, "steps": 10, "noise": 0.2, "epochs": 1, "seed": 100}
    problem = load_problem(write_problem(tmp_path / "agg.yaml", cfg))
    args = (problem, first.export_dir, first.checkpoint, 1, False)
    local = aggregate.closed_loop_episodes(*args)
    on_ray = aggregate.closed_loop_episodes(*args, ray_address=cluster)
    assert [e.index for e in on_ray] == [0, 1, 2]
    for a, b in zip(local, on_ray):
        assert np.array_equal(a.X, b.X) and np.array_equal(a.U, b.U)  # the same noise, the same plant
        assert (a.success, a.final_error, a.cost) == (b.success, b.final_error, b.cost)


def test_the_members_fits_on_ray_equal_the_local_fits(small_arm, cluster, cancels):
    problem, art, _ = small_arm
    data = dataset_mod.load(art.data_path)
    train = replace(problem.train, members=2, epochs=2)
    done = []
    local = members_mod.fit_members(data, problem.model, train, [0, 1], False)
    on_ray = members_mod.fit_members(
        data, problem.model, train, [0, 1], False, on_fit=lambda k, _: done.append(k), ray_address=cluster
    )
    assert done == [0, 1]
    assert cancels == []  # every fit handed over: nothing left to cancel
    for a, b in zip(local, on_ray):
        assert a["val_loss"] == b["val_loss"] and a["train"]["seed"] == b["train"]["seed"]
        for k, v in a["state_dict"].items():
            assert torch.equal(v, b["state_dict"][k]), k


def _dies_once(problem, controllers, job):
    """A job whose first try kills its worker process (its marker file not there yet); never the
    test's own process (``parent``)."""
    index, marker, parent = job
    if index == 1 and not os.path.exists(marker) and os.getpid() != parent:
        open(marker, "w").close()
        os._exit(1)
    return index, problem.name


def test_a_job_whose_worker_died_runs_again(small_arm, tmp_path, cluster):
    problem = small_arm[0]
    with Workers(problem, ("structured",), 2, cluster) as pool:
        assert not pool.in_process, "the jobs would run in the test's own process, not on Ray"
        out = sorted(pool.imap([(i, str(tmp_path / "died"), os.getpid()) for i in range(4)], _dies_once))
    assert (tmp_path / "died").exists()  # the worker did die once
    assert out == [(i, problem.name) for i in range(4)]


def _sleeps(problem, controllers, job):
    index, seconds = job
    time.sleep(seconds)
    return index, os.getpid()


def _meets(problem, controllers, job):
    """A job that returns once as many workers as ``job``'s count have each started one (a marker
    file per process in ``job``'s folder): every actor is up and initialised."""
    index, folder, count = job
    Path(folder, str(os.getpid())).touch()
    deadline = time.monotonic() + 120
    while len(os.listdir(folder)) < count and time.monotonic() < deadline:
        time.sleep(0.01)
    return index, os.getpid()


def test_each_job_goes_to_the_worker_that_is_free(small_arm, cluster, tmp_path):
    """The slow first job keeps one actor; every other job runs on the other one meanwhile (handed
    out in turn, as Ray's own pool does, half of them would wait behind the slow one). Both actors
    are started first, so that a slow start of one (a loaded machine) is not taken for a busy one."""
    with Workers(small_arm[0], ("structured",), 2, cluster) as pool:
        up = dict(pool.imap([(i, str(tmp_path), 2) for i in range(2)], _meets))
        assert len(set(up.values())) == 2
        out = dict(pool.imap([(0, 3.0)] + [(i, 0.05) for i in range(1, 7)], _sleeps))
    assert sorted(out) == list(range(7))
    assert out[0] not in {out[i] for i in range(1, 7)} and len({out[i] for i in range(1, 7)}) == 1


def test_a_build_on_ray_makes_the_local_artifacts(tmp_path, cluster):
    """``snocp train --ray``: members fitted as Ray tasks, a round's episodes on actors and its
    members refitted on Ray; the same checkpoint as the local build's."""
    cfg = small_arm_config()
    cfg["data"].update(trajectories=20, max_steps=60)
    cfg["model"]["hidden"] = [8, 8]
    cfg["train"].update(epochs=2, members=2)
    cfg["data"]["aggregation"] = {"rounds": 1, "episodes": 2, "steps": 8, "noise": 0.2, "epochs": 1, "seed": 100}
    problem = load_problem(write_problem(tmp_path / "m.yaml", cfg))
    local = build(problem, tmp_path / "local", progress=False)
    on_ray = build(problem, tmp_path / "ray", progress=False, ray_address=cluster)
    assert local.built == on_ray.built == ["data", "model", "export", "round 1"]
    assert local.rounds[0]["success_rate"] == on_ray.rounds[0]["success_rate"]
    assert local.rounds[0]["new_samples"] == on_ray.rounds[0]["new_samples"]
    for k, v in local.checkpoint["state_dict"].items():
        assert torch.equal(v, on_ray.checkpoint["state_dict"][k]), k


def test_a_single_models_fits_on_ray_make_the_local_artifacts(tmp_path, cluster, monkeypatch):
    """``train.members: 1``: the first fit and a round's retraining are Ray tasks too (one call of
    the Ray path each), with the local build's checkpoint."""
    cfg = small_arm_config()
    cfg["data"].update(trajectories=20, max_steps=60)
    cfg["model"]["hidden"] = [8, 8]
    cfg["train"].update(epochs=2)
    cfg["data"]["aggregation"] = {"rounds": 1, "episodes": 2, "steps": 8, "noise": 0.2, "epochs": 1, "seed": 100}
    problem = load_problem(write_problem(tmp_path / "one.yaml", cfg))
    assert problem.train.members == 1
    local = build(problem, tmp_path / "local", progress=False)
    real, calls = members_mod._fits_on_ray, []

    def spy(jobs, address):
        calls.append((len(jobs), address))
        return real(jobs, address)

    monkeypatch.setattr(members_mod, "_fits_on_ray", spy)
    on_ray = build(problem, tmp_path / "ray", progress=False, ray_address=cluster)
    assert calls == [(1, cluster), (1, cluster)]  # the first model, round 1's retraining
    assert local.built == on_ray.built == ["data", "model", "export", "round 1"]
    assert local.checkpoint["val_loss"] == on_ray.checkpoint["val_loss"]
    for k, v in local.checkpoint["state_dict"].items():
        assert torch.equal(v, on_ray.checkpoint["state_dict"][k]), k
