"""The worked examples of docs/own-system.md, run as a user would (small budgets): a plant in a
user's own file, gymnasium's Pendulum-v1 from a problem file alone, and a model learned from a
log of a machine snocp has no simulator of, driven in the user's own loop."""

from __future__ import annotations

import copy
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

import snocp
from snocp.problem import ConfigError, problem_from_dict

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _small(doc: dict) -> dict:
    doc = copy.deepcopy(doc)
    doc["data"].update(trajectories=40, max_steps=60)
    doc["train"]["epochs"] = 10
    doc["model"]["hidden"] = [16, 16]
    doc["ocp"]["horizon"] = 10
    doc["evaluation"].update(episodes=2, steps=15)
    doc["evaluation"]["success"]["hold_time"] = 0.2
    doc["structured"]["first_iterations"] = 3
    return doc


def test_own_plant_file_runs_with_spawned_workers(tmp_path):
    """env.import of a .py path: the id, the fixed 0.05 s step and the true dynamics all come from
    the user's file; two spawned workers import it themselves."""
    src = EXAMPLES / "own_plant" / "swingup.yaml"
    doc = _small(yaml.safe_load(src.read_text()))
    problem = problem_from_dict(doc, str(src), src.parent, "own_small")
    assert problem.env.dt == 0.05 and problem.plant.plant.id == "examples/TorquePendulum-v0"
    m = snocp.solve(problem, tmp_path, modes=("structured", "oracle"), progress=False, workers=2)
    assert set(m["modes"]) == {"structured", "oracle"}
    assert all(v["steps"] == 2 * 15 for v in m["modes"].values())
    csv = (tmp_path / problem.name / "latest-solve" / "steps.csv").read_text().splitlines()
    assert len(csv) == 1 + 2 * 2 * 15
    for name in ("states_structured.png", "states_oracle.png", "states_overlay.png"):  # drawn on the workers too
        assert (tmp_path / problem.name / "latest-solve" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_user_script_needs_no_main_guard(tmp_path):
    """A script that registers its plant and solves with workers, with no __main__ guard."""
    shutil.copy(EXAMPLES / "own_plant" / "torque_pendulum.py", tmp_path / "torque_pendulum.py")
    doc = _small(yaml.safe_load((EXAMPLES / "own_plant" / "swingup.yaml").read_text()))
    doc["evaluation"].update(episodes=2, steps=5)
    script = tmp_path / "run.py"
    script.write_text(
        textwrap.dedent(f"""
        import snocp
        doc = {doc!r}
        problem = snocp.load_problem(doc, name="script_small", base_dir={str(tmp_path)!r})
        m = snocp.solve(problem, {str(tmp_path / "r")!r}, modes=("structured",), progress=False, workers=2)
        print("SUCCESS_RATE", m["modes"]["structured"]["success_rate"])
    """)
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("SUCCESS_RATE") == 1  # the workers did not re-run the script


@pytest.mark.parametrize("where", ["module", "script"])
def test_env_registered_by_the_users_script_runs_with_workers(tmp_path, where):
    """A script that registers a gymnasium id itself (no env.import): with the env class in a
    module of its own the spawned workers get the registration; with the class defined in the
    script, which no other process can import, the episodes run in the script's process and it says so."""
    shutil.copy(EXAMPLES / "own_plant" / "torque_pendulum.py", tmp_path / "torque_pendulum.py")
    doc = _small(yaml.safe_load((EXAMPLES / "own_plant" / "swingup.yaml").read_text()))
    doc["evaluation"].update(episodes=2, steps=5)
    del doc["env"]["import"]
    doc["env"]["id"] = "mine/Pendulum-v0"
    for section in ("data", "evaluation"):  # a bare gymnasium id: no state setter, no start boxes
        for k in ("start_low", "start_high"):
            doc[section].pop(k, None)
    if where == "module":
        cls = "from torque_pendulum import TorquePendulumEnv"
    else:
        cls = "import torque_pendulum\nclass TorquePendulumEnv(torque_pendulum.TorquePendulumEnv):\n    pass"
    script = tmp_path / "run.py"
    script.write_text(
        "\n".join(
            [
                "import gymnasium as gym",
                "import snocp",
                cls,
                'gym.register(id="mine/Pendulum-v0", entry_point=TorquePendulumEnv, max_episode_steps=500)',
                f"problem = snocp.load_problem({doc!r}, name='registered_{where}', base_dir={str(tmp_path)!r})",
                f"m = snocp.solve(problem, {str(tmp_path / 'r')!r}, modes=('structured',), progress=False, workers=2)",
                'print("STEPS", m["modes"]["structured"]["steps"])',
                "",
            ]
        )
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "STEPS 10" in out.stdout
    assert ("running in this process" in out.stderr) == (where == "script"), out.stderr[-2000:]


def test_gymnasium_pendulum_from_a_problem_file_alone(tmp_path):
    src = EXAMPLES / "gym_pendulum" / "swingup.yaml"
    doc = yaml.safe_load(src.read_text())
    problem = snocp.load_problem(src)
    assert problem.env.dt == 0.05 and problem.nx == 3  # the step Pendulum-v1 declares
    bad = copy.deepcopy(doc)
    bad["env"]["dt"] = 0.1
    with pytest.raises(ConfigError, match=r"env.dt: Pendulum-v1 declares its time step \(env.unwrapped.dt = 0.05\)"):
        problem_from_dict(bad, "p.yaml")
    bad = copy.deepcopy(doc)
    bad["evaluation"].update(start_low=[0, 0, 0], start_high=[0, 0, 0])
    with pytest.raises(ConfigError, match="evaluation.start_low: Pendulum-v1 has no state setter"):
        problem_from_dict(bad, "p.yaml")
    bad = copy.deepcopy(doc)
    bad["data"]["probes"] = {"samples": 5, "state_low": [-1, -1, 0], "state_high": [1, 1, 0]}
    with pytest.raises(ConfigError, match="data.probes: Pendulum-v1 has no state setter"):
        problem_from_dict(bad, "p.yaml")
    small = _small(doc)
    small["data"]["max_steps"] = 30
    m = snocp.solve(
        problem_from_dict(small, str(src), src.parent, "pend_small"),
        tmp_path,
        modes=("structured", "autodiff_sqp"),
        progress=False,
        workers=1,
    )
    assert m["modes"]["structured"]["steps"] == 2 * 15


def test_logged_data_to_the_users_own_loop(tmp_path):
    """record a log -> ``snocp train`` (no plant) -> load_controller drives the 'machine'."""
    work = tmp_path / "logged_data"
    shutil.copytree(EXAMPLES / "logged_data", work, ignore=shutil.ignore_patterns("log.csv", "results"))
    rec = subprocess.run(
        [sys.executable, "record_log.py", "120"], cwd=work, capture_output=True, text=True, timeout=120
    )
    assert rec.returncode == 0, rec.stderr
    tr = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "train", "lift.yaml", "--results-dir", "results", "--quiet"],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert tr.returncode == 0 and "exports:" in tr.stdout, tr.stderr
    solve = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", "lift.yaml"], cwd=work, capture_output=True, text=True, timeout=60
    )
    assert solve.returncode == 2 and "Traceback" not in solve.stderr, solve.stderr
    assert solve.stderr.strip() == (
        "lift.yaml: env.id: snocp solve runs episodes on a plant and this problem names "
        "none; drive the model from data.source with snocp.load_controller"
    ), solve.stderr
    drive = subprocess.run([sys.executable, "drive.py"], cwd=work, capture_output=True, text=True, timeout=300)
    assert drive.returncode == 0, drive.stdout + drive.stderr[-2000:]
    finals = [float(line.split("=")[1].split()[0]) for line in drive.stdout.splitlines() if line.startswith("goal")]
    assert len(finals) == 2 and abs(finals[0] - 1.0) < 0.1 and abs(finals[1] + 0.5) < 0.1


def test_own_plant_on_ray_workers(tmp_path):
    """Ray's workers import the problem's plant file themselves, as the spawned pool's do."""
    pytest.importorskip("ray")
    from snocp.runs.compare import compare

    src = EXAMPLES / "own_plant" / "swingup.yaml"
    doc = _small(yaml.safe_load(src.read_text()))
    doc["evaluation"].update(episodes=2, steps=5)
    problem = problem_from_dict(doc, str(src), src.parent, "own_ray")
    rows, info = compare(
        problem, tmp_path, workers=2, modes=("structured", "oracle"), progress=False, ray_address="local"
    )
    assert [r["mode"] for r in rows] == ["structured", "oracle"] and info["overrides"]["ray"] == "local"
    assert all(r["fallback_steps"] == 0 for r in rows)


def test_mujoco_example_starts_where_it_is_told_and_balances(tmp_path):
    """gymnasium's MuJoCo InvertedPendulum-v5 through a user's state setter (MuJoCo's set_state):
    the plant starts exactly in the state asked for, and a small model's episodes run in both modes."""
    pytest.importorskip("mujoco")
    import numpy as np

    src = EXAMPLES / "mujoco_cartpole" / "balance.yaml"
    doc = _small(yaml.safe_load(src.read_text()))
    problem = problem_from_dict(doc, str(src), src.parent, "mujoco_small")
    assert problem.env.dt == pytest.approx(0.04) and problem.plant.plant.can_set_state
    env = problem.plant.make()
    try:
        x = np.array([0.1, -0.05, 0.2, -0.3])
        obs, _ = env.reset(seed=0, options={"state": x})
        np.testing.assert_allclose(obs, x, atol=1e-12)
    finally:
        env.close()
    m = snocp.solve(problem, tmp_path, progress=False, workers=1)
    assert set(m["modes"]) == {"structured", "autodiff"}
