"""The plant registry: any gymnasium id, a user's env by file path or entry point, the time step
from the env or the file, the state-setter protocol, and the Python route's messages."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import yaml

import snocp
from snocp.plants.plant import Plant, PlantError
from snocp.plants.registry import get_plant, register_plant
from snocp.plants.setup import make_env, resolve
from snocp.problem import ConfigError, problem_from_dict
from tests.conftest import ROOT

ENV_FILE = '''
import gymnasium as gym
import numpy as np

class Drift(gym.Env):
    """x' = x + dt (v), v' = v + dt u: a double integrator with no declared step."""
    def __init__(self, gain: float = 1.0, steps_per_call: int = 1):
        self.gain, self.steps_per_call = gain, steps_per_call
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.x = np.zeros(2)
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2)
        return self.x.astype(np.float32), {}
    def step(self, u):
        self.x = self.x + 0.1 * np.array([self.x[1], self.gain * float(np.asarray(u).ravel()[0])])
        return self.x.astype(np.float32), 0.0, False, False, {}
'''


def _doc(env: dict) -> dict:
    doc = copy.deepcopy(yaml.safe_load((ROOT / "problems" / "mountain_car.yaml").read_text()))
    doc["env"] = env
    for section in ("data", "evaluation"):
        doc[section].pop("start_low", None)
        doc[section].pop("start_high", None)
    return doc


def test_every_snocp_plant_is_in_the_one_registry():
    from snocp.plants.registry import registered_plants

    for env_id in ("snocp/TwoLinkArm-v0", "snocp/CartPoleSwingUp-v0", "snocp/ChainArm-v0", "MountainCarContinuous-v0"):
        assert env_id in registered_plants() and env_id in gym.registry
    assert get_plant("Pendulum-v1") == Plant(id="Pendulum-v1")  # defaults for any other id


def test_entry_point_by_file_path_and_dt_required_when_the_env_declares_none(tmp_path):
    (tmp_path / "drift.py").write_text(ENV_FILE)
    doc = _doc({"id": "test/Drift-v0", "entry_point": "drift.py:Drift", "kwargs": {"gain": 2}})
    with pytest.raises(
        ConfigError,
        match=r"p.yaml: env.dt: test/Drift-v0 declares no time step \(no "
        r"env.unwrapped.dt\): expected env.dt",
    ):
        problem_from_dict(doc, "p.yaml", tmp_path)
    doc["env"]["dt"] = 0.1
    problem = problem_from_dict(doc, "p.yaml", tmp_path)
    assert problem.env.dt == 0.1 and problem.plant.kwargs == {"gain": 2.0}  # int -> the float default's type
    assert not problem.plant.plant.can_set_state
    doc["env"]["kwargs"] = {"steps_per_call": 1.5}
    with pytest.raises(ConfigError, match="env.kwargs.steps_per_call: expected an integer, got 1.5"):
        problem_from_dict(doc, "p.yaml", tmp_path)


def test_spaces_must_be_boxes():
    with pytest.raises(PlantError, match="CartPole-v1: expected a 1-D Box action space"):
        resolve("CartPole-v1", None, {})


def test_unknown_id_suggests_a_close_one_and_how_to_register():
    with pytest.raises(
        PlantError,
        match=r"'Pendulum-v2' is not a registered gymnasium id \(did you mean 'Pendulum-v1'\?\); "
        r"name the module that registers it in env.import",
    ):
        resolve("Pendulum-v2", None, {})


def test_a_state_setter_function_gives_the_protocol(tmp_path):
    def set_state(env, x):
        env.unwrapped.state = np.array([np.arctan2(x[1], x[0]), x[2]])

    register_plant(
        Plant(
            id="test/SettablePendulum-v0",
            entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv",
            state_setter=set_state,
            max_episode_steps=200,
        )
    )
    env = make_env("test/SettablePendulum-v0")
    obs, _ = env.reset(seed=0, options={"state": [0.0, 1.0, 0.5]})
    np.testing.assert_allclose(obs, [0.0, 1.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(env.unwrapped.state, [np.pi / 2, 0.5])
    obs2, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert obs2[1] == pytest.approx(1.0, abs=1e-2)  # it really started upright
    doc = _doc({"id": "test/SettablePendulum-v0"})
    doc["task"]["goal_state"] = [1.0, 0.0, 0.0]
    doc["ocp"].update(
        Q=[1, 1, 1], Q_terminal=[1, 1, 1], x_lower=[-2, -2, -9], x_upper=[2, 2, 9], u_lower=[-2], u_upper=[2]
    )
    doc["evaluation"].update(start_low=[1, 0, 0], start_high=[1, 0, 0], steps=100)  # (the id's TimeLimit: 200)
    doc["evaluation"]["success"] = {"kind": "final_state", "tolerance": [0.1, 0.1, 0.1]}
    doc["model"]["state_offset"] = None
    problem = problem_from_dict(doc, "p.yaml", tmp_path)
    assert problem.env.dt == 0.05 and problem.plant.plant.can_set_state  # Pendulum's own dt attribute


def test_python_route_gives_the_yaml_routes_messages():
    doc = yaml.safe_load((ROOT / "problems" / "arm_reach.yaml").read_text())
    doc["ocp"]["horizon"] = -3
    with pytest.raises(ConfigError, match=r"^<python>: ocp.horizon: expected a positive integer, got -3$"):
        snocp.load_problem(doc)
    doc["ocp"]["horizon"] = 10
    p = snocp.load_problem(doc, name="arm_py")
    assert p.name == "arm_reach" and p.ocp.horizon == 10 and p.env.dt == 0.05


def test_plant_setup_travels_to_workers_by_id():
    import pickle

    register_plant(
        Plant(
            id="test/Lambda-v0",
            entry_point="snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv",
            dt_kwarg="dt",
            state_setter=True,
            vector_field=lambda x, u: x,
        )
    )  # a lambda: not picklable
    setup = resolve("test/Lambda-v0", 0.05, {})
    again = pickle.loads(pickle.dumps(setup))
    assert again.plant is get_plant("test/Lambda-v0") and again.dt == 0.05 and again.kwargs == setup.kwargs


def test_env_kwargs_take_yaml_exponent_numbers_as_every_field_does():
    """YAML 1.1 reads 15e-1 (no dot) as a string; env.kwargs takes it as the number, as config does,
    in a list too, and still rejects a string that is no number."""
    from snocp.plants.kwargs import _check_value

    assert _check_value("max_torque", "15e-1", float) == 1.5
    assert _check_value("max_torque", ["1e1", 2.0], list) == [10.0, 2.0]
    with pytest.raises(PlantError, match="expected a number, got 'abc'"):
        _check_value("max_torque", "abc", float)
    with pytest.raises(PlantError, match="finite"):
        _check_value("max_torque", "1e999", float)


def test_more_evaluation_steps_than_the_envs_time_limit_is_an_error(tmp_path):
    """gymnasium's TimeLimit would end every episode at max_episode_steps without a word."""
    doc = yaml.safe_load((ROOT / "examples" / "gym_pendulum" / "swingup.yaml").read_text())
    doc["evaluation"]["steps"] = 201  # Pendulum-v1 is registered with 200
    with pytest.raises(
        ConfigError,
        match=r"^x\.yaml: evaluation\.steps: expected at most 200 \(the env's "
        r"max_episode_steps: raise it in env\.kwargs\), got 201$",
    ):
        problem_from_dict(doc, "x.yaml", tmp_path)
    doc["env"].setdefault("kwargs", {})["max_episode_steps"] = 300
    assert problem_from_dict(doc, "x.yaml", tmp_path).evaluation.steps == 201


def test_a_bad_log_without_a_plant_names_the_problem_file_and_data_source(tmp_path):
    import shutil
    import subprocess
    import sys

    shutil.copytree(
        ROOT / "examples" / "logged_data",
        tmp_path,
        dirs_exist_ok=True,
        ignore=shutil.ignore_patterns("log.csv", "results"),
    )
    subprocess.run([sys.executable, "record_log.py", "5"], cwd=tmp_path, check=True, capture_output=True, timeout=120)
    doc = yaml.safe_load((tmp_path / "lift.yaml").read_text())
    doc["data"].pop("state_columns", None)  # the log's columns are not x0, x1, ...
    with pytest.raises(ConfigError) as info:
        problem_from_dict(doc, "lift.yaml", tmp_path)
    msg = str(info.value)
    assert msg.startswith("lift.yaml: data.source: ") and "log.csv" in msg and "\n" not in msg


def test_a_registered_plant_whose_gymnasium_id_was_dropped_resolves_again():
    """A user's module registers its plant once, on first import; if gymnasium's registry loses
    the id afterwards (a caller restoring its registry), resolving the plant registers it again
    instead of reporting an unknown id that its own hint names."""
    plant = register_plant(
        Plant(id="test/DroppedDrift-v0", entry_point="gymnasium.envs.classic_control:PendulumEnv", max_episode_steps=50)
    )
    del gym.registry[plant.id]
    setup = resolve(plant.id, None, {})
    assert plant.id in gym.registry and setup.dt == pytest.approx(0.05)


def _fresh_python(code: str) -> str:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_import_snocp_loads_neither_pybullet_nor_gymnasium():
    assert (
        _fresh_python("import snocp, sys; print('pybullet' in sys.modules, 'gymnasium' in sys.modules)")
        == "False False"
    )


def test_snocp_plants_load_on_first_use():
    """After ``import snocp``, importing gymnasium registers snocp's ids; the registry loads a plant's
    spec when asked (still without PyBullet), and PyBullet comes with the first PyBullet env."""
    code = """
import sys
import snocp
import gymnasium as gym
ids = ("snocp/TwoLinkArm-v0", "snocp/CartPoleSwingUp-v0", "snocp/ChainArm-v0")
print(all(i in gym.registry for i in ids), "pybullet" in sys.modules)
print(snocp.get_plant("snocp/TwoLinkArm-v0").state_setter, "pybullet" in sys.modules)
gym.make("snocp/CartPoleSwingUp-v0").reset(seed=0)
print("pybullet" in sys.modules)
gym.make("snocp/TwoLinkArm-v0", dt=0.05).reset(seed=0)
print("pybullet" in sys.modules)
"""
    assert _fresh_python(code).splitlines() == ["True False", "True False", "False", "True"]


def test_gymnasium_imported_first_gets_the_ids_at_import_snocp():
    assert _fresh_python("import gymnasium as gym, snocp; print('snocp/ChainArm-v0' in gym.registry)") == "True"


def test_the_table_of_snocps_plants_matches_their_modules():
    import importlib

    from snocp.plants.envs import BUILTIN

    for env_id, (module, cls, limit) in BUILTIN.items():
        plant = importlib.import_module(module).PLANT
        assert plant.id == env_id and get_plant(env_id) is plant
        assert plant.entry_point == (f"{module}:{cls}" if cls else None)
        assert plant.max_episode_steps == limit
        if cls:
            assert gym.registry[env_id].entry_point == plant.entry_point
            assert gym.registry[env_id].max_episode_steps == limit


def test_a_spec_registered_for_a_snocp_id_before_its_first_use_is_kept():
    code = """
import snocp
from snocp.plants.plant import Plant
from snocp.plants.registry import get_plant, register_plant, registered_plants
ENTRY = "snocp.plants.envs.cartpole_swingup:CartPoleSwingUpEnv"
mine = register_plant(Plant(id="snocp/CartPoleSwingUp-v0", entry_point=ENTRY,
                            dt_kwarg="dt", state_labels=("mine",)))
registered_plants()
print(get_plant("snocp/CartPoleSwingUp-v0") is mine)
"""
    assert _fresh_python(code) == "True"
