"""The seed sweep and its floors (``snocp sweep``, benchmarks/floors.yaml): the check fails on a
model that cannot do the task, names the figure and the floor, and every shipped problem has floors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import yaml

from snocp.problem import load_problem
from snocp.runs import floors, sweep
from tests.conftest import write_problem

ROOT = Path(__file__).resolve().parents[1]
FLOORS = ROOT / "benchmarks" / "floors.yaml"
SWEEP = [sys.executable, "-m", "snocp.cli", "sweep"]


def _result(success: float, ret: float, err: float) -> dict:
    return {
        "name": "p",
        "seed": 7,
        "modes": {
            "structured": {
                "success_rate": success,
                "mean_env_return": ret,
                "final_error_median": err,
                "successes": int(round(100 * success)) if success == success else 0,
                "episodes": 100,
            }
        },
    }


def test_below_floors_sees_each_kind_of_floor():
    limits = {"structured": {"success_rate": 1.0, "mean_env_return": 93.0, "final_error_median": 0.05}}
    assert floors.below_floors(_result(1.0, 93.0, 0.05), limits) == []  # at the floor: passes
    low = floors.below_floors(_result(0.99, 92.9, 0.051), limits)
    assert [line.split(": ")[2].split()[0] for line in low] == ["success_rate", "mean_env_return", "final_error_median"]
    assert "expected >= 1" in low[0] and "99/100 episodes of seed 7" in low[0]
    assert "expected <= 0.05" in low[2]
    assert floors.below_floors(_result(float("nan"), 95.0, 0.0), {"structured": {"success_rate": 0.5}})
    assert floors.below_floors(_result(1.0, 95.0, 0.0), {"autodiff": {"success_rate": 0.5}}) == ["p: autodiff: not run"]


def test_every_shipped_problem_has_floors():
    table = floors.load_floors(FLOORS)
    shipped = {p.stem for p in (ROOT / "problems").glob("*.yaml")}
    assert shipped <= set(table)
    for name, entry in table.items():
        problem = yaml.safe_load((ROOT / entry["problem"]).read_text())
        assert problem["name"] == name
        assert entry["seed"] != problem["evaluation"]["seed"]  # held out
        assert "structured" in entry["floors"]
    assert table["mountain_car"]["ci"] and table["mountain_car"]["episodes"] >= 100
    assert table["mountain_car"]["floors"]["structured"] == {"success_rate": 1.0, "mean_env_return": 93.0}


def test_the_check_fails_on_a_broken_model(tmp_path):
    """The mountain car trained for one epoch on 30 rollouts (a model that has learned nothing
    useful): ``--check`` exits 1 and names the problem, the mode, the figure and its floor."""
    cfg = yaml.safe_load((ROOT / "problems" / "mountain_car.yaml").read_text())
    cfg["name"] = "mountain_car_broken"
    cfg["data"].update(trajectories=30, max_steps=50)
    cfg["train"].update(epochs=1)
    cfg["evaluation"].update(steps=150)
    write_problem(tmp_path / "mountain_car_broken.yaml", cfg)
    table = {
        "mountain_car_broken": {
            "problem": str(tmp_path / "mountain_car_broken.yaml"),
            "seed": 1000,
            "episodes": 4,
            "ci": True,
            "floors": {"structured": {"success_rate": 1.0, "mean_env_return": 93.0}},
        }
    }
    (tmp_path / "floors.yaml").write_text(yaml.safe_dump(table))
    out = subprocess.run(
        [
            *SWEEP,
            "--check",
            "--ci",
            "--floors",
            str(tmp_path / "floors.yaml"),
            "--results-dir",
            str(tmp_path / "results"),
            "--workers",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 1, out.stdout + out.stderr
    assert "below floor: mountain_car_broken: structured: success_rate 0, expected >= 1" in out.stderr
    assert "mean_env_return" in out.stderr
    assert "floors: 1 problem(s), 2 below floor" in out.stdout
    assert list((tmp_path / "results" / "sweeps").glob("mountain_car_broken-seed1000-4.json"))


def test_jobs_build_the_models_side_by_side_with_the_figures_of_one_at_a_time(tmp_path):
    """``--jobs 2``: both problems' models built in two processes at once, each swept once built;
    the tables in the floors file's order, each missed floor named, every episode with the figures
    of ``--jobs 1``."""
    cfg = yaml.safe_load((ROOT / "problems" / "mountain_car.yaml").read_text())
    table = {}
    for name, seed in (("car_a", 0), ("car_b", 1)):
        cfg = {**cfg, "name": name, "data": {**cfg["data"], "trajectories": 30, "max_steps": 50, "seed": seed}}
        cfg["train"] = {**cfg["train"], "epochs": 1}
        cfg["evaluation"] = {**cfg["evaluation"], "steps": 100}
        write_problem(tmp_path / f"{name}.yaml", cfg)
        table[name] = {
            "problem": str(tmp_path / f"{name}.yaml"),
            "seed": 1000,
            "episodes": 2,
            "floors": {"structured": {"success_rate": 1.0, "mean_env_return": 93.0}},
        }
    (tmp_path / "floors.yaml").write_text(yaml.safe_dump(table))
    records = {}
    for jobs in ("2", "1"):
        results = tmp_path / f"results{jobs}"
        args = ["--check", "--floors", str(tmp_path / "floors.yaml"), "--results-dir", str(results)]
        out = subprocess.run(
            [*SWEEP, *args, "--workers", "1", "--jobs", jobs, "--quiet"], capture_output=True, text=True, timeout=600
        )
        assert out.returncode == 1, out.stdout + out.stderr
        built = sorted(line.split()[1] for line in out.stdout.splitlines() if line.startswith("built: "))
        assert built == (["car_a", "car_b"] if jobs == "2" else []), out.stdout
        written = [line for line in out.stdout.splitlines() if line.startswith("written: ")]
        assert [Path(line.split()[-1]).name for line in written] == ["car_a-seed1000-2.json", "car_b-seed1000-2.json"]
        for name in ("car_a", "car_b"):
            assert f"below floor: {name}: structured: " in out.stderr
        records[jobs] = [
            [
                (e["success"], e["steps"], e["final_error"])
                for e in json.loads(Path(line.split()[-1]).read_text())["episode_records"]["structured"]
            ]
            for line in written
        ]
    assert records["2"] == records["1"]
    bad = subprocess.run([*SWEEP, *args, "--jobs", "0"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--jobs: expected a count >= 1, got 0" in bad.stderr, bad.stderr
    alone = subprocess.run([*SWEEP, str(tmp_path / "car_a.yaml"), "--jobs", "2"], capture_output=True, text=True)
    assert alone.returncode == 2 and "--jobs: only with --check" in alone.stderr, alone.stderr


def test_settings_change_the_problem_and_are_checked(tmp_path):
    problem = load_problem(
        ROOT / "problems" / "mountain_car.yaml", settings=["ocp.horizon=40", "structured.disturbance_gain=0.5"]
    )
    assert problem.ocp.horizon == 40 and problem.structured.disturbance_gain == 0.5
    out = subprocess.run(
        [
            *SWEEP,
            str(ROOT / "problems" / "mountain_car.yaml"),
            "--set",
            "ocp.horizon=abc",
            "--results-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "ocp.horizon" in out.stderr and "Traceback" not in out.stderr


def test_the_baseline_check_names_every_changed_episode():
    rec = {
        "index": 0,
        "success": True,
        "steps": 80,
        "iterations": 400,
        "final_error": 0.0488,
        "cost": 70.3,
        "env_return": 94.7,
    }
    baseline = {"episode_records": {"structured": [rec, {**rec, "index": 1}]}}
    same = {
        "name": "p",
        "episode_records": {"structured": [dict(rec, final_error=0.0488 * (1 + 1e-9)), {**rec, "index": 1}]},
    }
    assert floors.changed_episodes(same, baseline) == []  # float noise passes
    moved = {
        "name": "p",
        "episode_records": {"structured": [rec, {**rec, "index": 1, "iterations": 401, "cost": 70.4}]},
    }
    assert floors.changed_episodes(moved, baseline) == [
        "p: structured episode 1: iterations 400 -> 401, cost 70.3 -> 70.4"
    ]
    assert floors.changed_episodes({"name": "p", "episode_records": {"autodiff": [rec]}}, baseline) == [
        "p: autodiff: no baseline episodes"
    ]


def test_every_ci_floor_has_a_recorded_baseline_of_its_episodes():
    table = floors.load_floors(FLOORS)
    for name, entry in table.items():
        if not entry.get("ci"):
            continue
        import json

        baseline = json.loads(floors.baseline_path(name, FLOORS).read_text())
        for mode, limits in entry["floors"].items():
            assert len(baseline["episode_records"][mode]) == limits.get("episodes", entry["episodes"])


def test_a_sweep_seed_of_the_aggregation_rounds_is_refused(tmp_path):
    out = subprocess.run(
        [
            *SWEEP,
            str(ROOT / "problems" / "chain6_reach.yaml"),
            "--seed",
            "1003",
            "--results-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2 and "aggregation rounds" in out.stderr and "Traceback" not in out.stderr


def test_eval_settings_change_the_controller_on_the_files_model(small_arm):
    """--eval-set: the episodes run the changed controller on the model of the file as it is
    (here a shorter horizon), the result names the settings and is written under its own name."""
    problem, art, results = small_arm
    plain = sweep.run_one(str(problem.path), 5000, 2, ("structured",), 1, str(results), None, False)
    short = sweep.run_one(
        str(problem.path), 5000, 2, ("structured",), 1, str(results), None, False, eval_settings=["ocp.horizon=6"]
    )
    assert plain["model"] == short["model"] == art.model_info["hash"]
    assert short["eval_settings"] == ["ocp.horizon=6"] and "eval_settings" not in plain
    its = lambda r: [e["iterations"] for e in r["episode_records"]["structured"]]
    assert its(plain) != its(short)
    written = sorted(p.name for p in (Path(results) / "sweeps").glob(f"{problem.name}-seed5000-2*.json"))
    assert len(written) == 2 and f"{problem.name}-seed5000-2.json" in written


def test_eval_settings_reach_the_controller_sections_only(tmp_path):
    for extra in (["--eval-set", "model.hidden=[8]"], ["--check", "--eval-set", "ocp.horizon=10"]):
        out = subprocess.run(
            [*SWEEP, str(ROOT / "problems" / "mountain_car.yaml"), *extra, "--results-dir", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 2 and "--eval-set" in out.stderr and "Traceback" not in out.stderr
        assert len(out.stderr.strip().splitlines()) == 1
