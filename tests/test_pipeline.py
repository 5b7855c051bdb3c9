"""The artifact cache: reuse, rebuild on change or mismatch, atomic writes, reproducibility."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from snocp.model import train
from snocp.problem import load_problem
from snocp.runs.cache import hashes
from snocp.runs.pipeline import build
from snocp.util.artifacts import atomic_path, current_umask, write_text
from tests.conftest import small_arm_config, write_problem


def test_second_build_reuses_everything(small_arm):
    problem, art, results = small_arm
    again = build(problem, results, progress=False)
    assert again.built == []
    assert again.checkpoint_path == art.checkpoint_path


def test_hash_follows_the_sections_that_made_the_artifact(tmp_path):
    cfg = small_arm_config()
    a = load_problem(write_problem(tmp_path / "a.yaml", cfg))
    cfg["ocp"]["horizon"] = 7  # solve-time only: same data and model
    b = load_problem(write_problem(tmp_path / "b.yaml", cfg))
    cfg["train"]["epochs"] = 3  # changes the model, not the data
    c = load_problem(write_problem(tmp_path / "c.yaml", cfg))
    assert hashes(a) == hashes(b)
    assert hashes(a)["data"] == hashes(c)["data"] and hashes(a)["model"] != hashes(c)["model"]
    cfg["train"]["epochs"] = a.train.epochs
    cfg["ocp"]["fd_method"] = "central"  # changes the exported fd function, not the model
    d = load_problem(write_problem(tmp_path / "d.yaml", cfg))
    assert hashes(a)["model"] == hashes(d)["model"] and hashes(a)["export"] != hashes(d)["export"]
    cfg["ocp"]["fd_method"] = a.ocp.fd_method
    cfg["train"]["threads"] = 1  # the default: the same cache key as without it
    e = load_problem(write_problem(tmp_path / "e.yaml", cfg))
    cfg["train"]["threads"] = 2  # other float rounding: another model
    f = load_problem(write_problem(tmp_path / "f.yaml", cfg))
    assert (
        hashes(a) == hashes(e) and hashes(a)["data"] == hashes(f)["data"] and hashes(a)["model"] != hashes(f)["model"]
    )


def test_mismatched_checkpoint_is_rebuilt_not_used(small_arm, tmp_path):
    problem, art, results = small_arm
    import shutil

    shutil.copytree(results, tmp_path / "r")
    ckpt_path = tmp_path / "r" / "cache" / art.checkpoint_path.name
    ckpt = train.load_checkpoint(ckpt_path)
    ckpt["hash"] = "somethingelse"
    torch.save(ckpt, ckpt_path)
    # The export still records the right model, so a run that needs only the export uses it; the
    # checkpoint itself, once asked for, is refused, and --force rebuilds.
    lazy = build(problem, tmp_path / "r", progress=False)
    assert lazy.built == [] and lazy.model_info["hash"] == hashes(problem)["model"]
    with pytest.raises(ValueError, match="rerun with --force"):
        _ = lazy.checkpoint
    # Without a usable export record, the mismatched checkpoint is found at once and rebuilt.
    (lazy.export_dir / "model.json").unlink()
    rebuilt = build(problem, tmp_path / "r", progress=False)
    assert rebuilt.built == ["model", "export"]
    assert train.load_checkpoint(ckpt_path)["hash"] == hashes(problem)["model"]
    assert build(problem, tmp_path / "r", progress=False).checkpoint["hash"] == hashes(problem)["model"]


def test_a_cached_run_needs_no_torch(small_arm, tmp_path):
    """With the export complete, build, the structured and autodiff controllers and the run's
    metrics come from the export alone: torch is never imported (about a second per process)."""
    problem, art, results = small_arm
    code = (
        "import sys\n"
        "from snocp.problem import load_problem\n"
        "from snocp.runs.pipeline import build\n"
        "from snocp.runs.controller import controller_for\n"
        f"p = load_problem({str(problem.path)!r})\n"
        f"art = build(p, {str(results)!r}, progress=False)\n"
        "for mode in ('structured', 'autodiff_sqp', 'autodiff'):\n"
        "    c = controller_for(p, art, mode)\n"
        "    c.reset(); c(p.task.goal_state)\n"
        "print(art.built, art.model_info['samples'], 'torch' in sys.modules)\n"
    )
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "False" and out.stdout.startswith("[]")


def test_interrupted_write_leaves_no_artifact(tmp_path):
    target = tmp_path / "data-x.npz"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise KeyboardInterrupt
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_written_files_follow_the_umask_not_mkstemp(small_arm, tmp_path):
    """Atomic writes go through mkstemp/mkdtemp (0600/0700); the results must not stay private."""
    import os

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "table.md", "x\n")
        assert (tmp_path / "table.md").stat().st_mode & 0o777 == 0o644
        assert current_umask() == 0o022
    finally:
        os.umask(old)
    _, art, _ = small_arm
    mask = current_umask()
    assert art.export_dir.stat().st_mode & 0o777 == 0o777 & ~mask
    assert art.checkpoint_path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_same_config_same_metrics(tmp_path):
    """Two runs from empty caches give identical numbers apart from timings."""
    from snocp.runs.solve import solve

    cfg = small_arm_config()
    cfg["data"].update(trajectories=20, max_steps=50)
    cfg["train"]["epochs"] = 3
    cfg["evaluation"].update(episodes=1, steps=5)
    problem = load_problem(write_problem(tmp_path / "p.yaml", cfg))
    runs = [solve(problem, tmp_path / f"r{i}", progress=False) for i in range(2)]

    def strip(m):
        m = json.loads(json.dumps(m))
        m.pop("results_dir")
        m.pop("comparison", None)
        run = m.pop("run")  # when and from what cache: differs by design
        m["problem_hash"] = run["problem_hash"]
        for s in m["modes"].values():
            for k in ("step_time_ms", "solver_time_ms"):
                s.pop(k)
        return m

    assert strip(runs[0]) == strip(runs[1])
    csv0 = (tmp_path / "r0" / problem.name / "latest" / "steps.csv").read_text().splitlines()
    csv1 = (tmp_path / "r1" / problem.name / "latest" / "steps.csv").read_text().splitlines()
    drop = lambda rows: [",".join(r.split(",")[:-5] + r.split(",")[-3:]) for r in rows]  # noqa: E731
    assert drop(csv0) == drop(csv1)
    for f in (
        "metrics.json",
        "steps.csv",
        "states_structured.png",
        "states_overlay.png",
        "AB.casadi",
        "dynamics_structured.casadi",
        "dynamics_autodiff.casadi",
    ):
        assert (tmp_path / "r0" / problem.name / "latest" / f).exists(), f
    m = json.loads((tmp_path / "r0" / problem.name / "latest" / "metrics.json").read_text())
    assert set(m["modes"]) == {"structured", "autodiff"}
    assert np.isfinite(m["modes"]["structured"]["step_time_ms"]["p90"])


def test_normalized_loss_is_keyed_and_fits_small_entries(tmp_path):
    """train.normalize_loss: a new model hash only when on; and on data whose xdot entries differ
    in scale by 1000x it fits the small entry far better than the plain loss does."""
    from snocp.data.dataset import Dataset
    from snocp.problem import ModelConfig, TrainConfig

    cfg = small_arm_config()
    a = load_problem(write_problem(tmp_path / "a.yaml", cfg))
    cfg["train"]["normalize_loss"] = False
    b = load_problem(write_problem(tmp_path / "b.yaml", cfg))
    cfg["train"]["normalize_loss"] = True
    c = load_problem(write_problem(tmp_path / "c.yaml", cfg))
    assert hashes(a) == hashes(b) and hashes(a)["model"] != hashes(c)["model"]

    rng = np.random.default_rng(0)
    x, u = rng.uniform(-1, 1, (2000, 2)), rng.uniform(-1, 1, (2000, 1))
    xdot = np.column_stack([0.01 * np.sin(3 * x[:, 0]), 10.0 * (x[:, 0] * x[:, 1] + u[:, 0])])
    ds = Dataset(x, u, xdot, np.arange(2000) % 20, {})
    rel = {}
    for norm in (False, True):
        ck = train.fit(
            ds, ModelConfig(hidden=(32, 32)), TrainConfig(epochs=40, batch_size=64, normalize_loss=norm), progress=False
        )
        with torch.no_grad():
            pred = train.build_model(ck)(torch.from_numpy(x), torch.from_numpy(u)).numpy()
        rel[norm] = np.sqrt(np.mean((pred[:, 0] - xdot[:, 0]) ** 2)) / xdot[:, 0].std()
    assert rel[True] < 0.5 * rel[False], rel


def test_control_scales_shrink_the_random_controls_per_trajectory(tmp_path):
    """data.control_scales [1, 0.25]: even trajectories draw from the whole torque box, odd ones
    from a quarter of it about its centre, and move the arm more slowly; keyed in the data hash."""
    from snocp.data import collect as data_mod

    cfg = small_arm_config()
    cfg["data"].update(trajectories=6, max_steps=40)
    plain = load_problem(write_problem(tmp_path / "a.yaml", cfg))
    cfg["data"]["control_scales"] = [1.0, 0.25]
    scaled = load_problem(write_problem(tmp_path / "b.yaml", cfg))
    assert hashes(plain)["data"] != hashes(scaled)["data"]
    d = scaled.data
    data = data_mod.collect(
        scaled.plant.make,
        scaled.env.dt,
        d.trajectories,
        d.max_steps,
        d.seed,
        d.start_low,
        d.start_high,
        False,
        d.hold_steps,
        d.control_scales,
    )
    limit = np.array(scaled.ocp.u_upper)
    full, quarter = data.traj % 2 == 0, data.traj % 2 == 1
    assert np.all(np.abs(data.u[quarter]) <= 0.25 * limit + 1e-9)
    assert np.abs(data.u[full]).max(axis=0) == pytest.approx(limit, rel=0.05)  # the whole box is used
    assert np.abs(data.xdot[quarter][:, 1::2]).mean() < 0.6 * np.abs(data.xdot[full][:, 1::2]).mean()
    assert data.meta["control_scales"] == [1.0, 0.25]


def test_probes_add_one_step_transitions_from_the_state_box(tmp_path):
    """data.probes: each probe is the plant set to a state drawn in the box (here at rest, at any
    angle), one uniform control, one step; a trajectory of its own, keyed in the data hash, and
    appended to the random rollouts by the pipeline."""
    from snocp.data import collect as data_mod
    from snocp.data import dataset as dataset_mod

    cfg = small_arm_config()
    cfg["data"].update(trajectories=3, max_steps=20)
    plain = load_problem(write_problem(tmp_path / "a.yaml", cfg))
    cfg["data"]["probes"] = {
        "samples": 40,
        "state_low": [-2.0, 0.0, -1.0, 0.0],
        "state_high": [2.0, 0.0, 1.0, 0.0],
        "seed": 3,
    }
    probed = load_problem(write_problem(tmp_path / "b.yaml", cfg))
    assert hashes(plain)["data"] != hashes(probed)["data"]
    p = probed.data.probes
    data = data_mod.probe(
        probed.plant.make,
        probed.env.dt,
        p.samples,
        p.state_low,
        p.state_high,
        p.seed,
        first_traj=7,
        progress=False,
        control_scale=p.control_scale,
    )
    assert data.samples == 40 and list(data.traj) == list(range(7, 47))
    assert np.all(data.x[:, [1, 3]] == 0.0)
    assert np.all(np.abs(data.x[:, 0]) <= 2.0) and np.all(np.abs(data.x[:, 2]) <= 1.0)
    assert data.x[:, 0].std() > 0.5  # drawn across the box, not one state
    limit = np.array(probed.ocp.u_upper)
    assert np.all(np.abs(data.u) <= limit) and np.all(np.abs(data.u).max(axis=0) > 0.5 * limit)
    # the recorded xdot is the plant's own step from that state under that control
    env = probed.plant.make()
    for i in (0, 17, 39):
        obs, _ = env.reset(options={"state": data.x[i]})
        obs, *_ = env.step(data.u[i].astype(env.action_space.dtype))
        np.testing.assert_allclose(
            data.xdot[i], (data_mod.plant_state(env, obs) - data.x[i]) / probed.env.dt, atol=1e-9
        )
    env.close()
    # control_scale 0: the centre of the box (no torque), so a probe at rest shows the drift alone
    still = data_mod.probe(
        probed.plant.make, probed.env.dt, 5, p.state_low, p.state_high, p.seed, 0, progress=False, control_scale=0.0
    )
    assert np.all(still.u == 0.5 * (np.array(probed.ocp.u_lower) + limit))
    np.testing.assert_array_equal(still.x, data.x[:5])  # the same states: the seed draws them
    # the pipeline appends them to the rollouts
    from snocp.runs.pipeline import build

    art = build(probed, results_dir=tmp_path / "results", progress=False)
    ds = dataset_mod.load(art.data_path)
    assert ds.meta["probes"] == 40 and ds.samples == ds.meta["samples"]
    assert np.sum(np.all(ds.x[:, [1, 3]] == 0.0, axis=1)) >= 40
    assert len(np.unique(ds.traj)) == 3 + 40
