"""The plants. Importing this package registers snocp's own gymnasium ids.

``ENV_SPECS`` says, for each environment id a problem file may name, whether the env takes
its time step as a ``dt`` keyword (snocp's own envs) or has a fixed one (gymnasium's
mountain car, whose step is implicitly 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym


@dataclass(frozen=True)
class EnvSpec:
    id: str
    takes_dt: bool
    state_labels: tuple
    adapter: str | None = None   # "module:callable" wrapping the made env (e.g. to set start states)


ENV_SPECS = {
    "snocp/TwoLinkArm-v0": EnvSpec("snocp/TwoLinkArm-v0", True,
                                   ("theta1 [rad]", "theta1_dot [rad/s]", "theta2 [rad]", "theta2_dot [rad/s]")),
    "snocp/CartPoleSwingUp-v0": EnvSpec("snocp/CartPoleSwingUp-v0", True,
                                        ("x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]")),
    "snocp/ChainArm-v0": EnvSpec("snocp/ChainArm-v0", True, ()),   # labels: theta_i, theta_i_dot
    "MountainCarContinuous-v0": EnvSpec("MountainCarContinuous-v0", False, ("position", "velocity"),
                                        adapter="snocp.envs.mountain_car:MountainCarAdapter"),
}


def known_env_ids() -> tuple[str, ...]:
    return tuple(ENV_SPECS)


def _register() -> None:
    if "snocp/TwoLinkArm-v0" not in gym.registry:
        gym.register(id="snocp/TwoLinkArm-v0", entry_point="snocp.envs.two_link_arm:TwoLinkArmEnv",
                     max_episode_steps=None)
    if "snocp/ChainArm-v0" not in gym.registry:
        gym.register(id="snocp/ChainArm-v0", entry_point="snocp.envs.chain_arm:ChainArmEnv", max_episode_steps=None)
    if "snocp/CartPoleSwingUp-v0" not in gym.registry:
        gym.register(id="snocp/CartPoleSwingUp-v0", entry_point="snocp.envs.cartpole_swingup:CartPoleSwingUpEnv",
                     max_episode_steps=None)


_register()


def make_env(env_id: str, dt: float, kwargs: dict | None = None) -> gym.Env:
    """Create the plant named in a problem file, passing ``dt`` where the env takes it."""
    kwargs = dict(kwargs or {})
    spec = ENV_SPECS[env_id]
    if spec.takes_dt:
        kwargs["dt"] = dt
    env = gym.make(env_id, **kwargs)
    if spec.adapter:
        import importlib

        module, name = spec.adapter.split(":")
        env = getattr(importlib.import_module(module), name)(env)
    return env
