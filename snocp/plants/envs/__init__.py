"""snocp's own plants, one file each, loaded on first use.

``BUILTIN`` names them: their gymnasium ids are registered as soon as gymnasium is imported
(:func:`register_ids`, with entry points that gymnasium imports when it makes the env), and
their :class:`~snocp.Plant` specs enter the plant registry the first time it is asked
about them (``snocp.plants.registry``): the same registry a user's plant goes into. Importing this
package imports neither gymnasium nor PyBullet; PyBullet is imported when a PyBullet env is
first made (:data:`pybullet`).
"""

from __future__ import annotations

import os
import sys

# gymnasium id -> (module, env class or None for an id gymnasium itself registers, max_episode_steps);
# the module's PLANT holds the rest (tests/test_plants.py checks that the two agree).
BUILTIN = {
    "snocp/TwoLinkArm-v0": ("snocp.plants.envs.two_link_arm", "TwoLinkArmEnv", 500),
    "snocp/CartPoleSwingUp-v0": ("snocp.plants.envs.cartpole_swingup", "CartPoleSwingUpEnv", 500),
    "snocp/ChainArm-v0": ("snocp.plants.envs.chain_arm", "ChainArmEnv", 500),
    "snocp/DoublePendulumCart-v0": ("snocp.plants.envs.double_pendulum_cart", "DoublePendulumCartEnv", 500),
    "MountainCarContinuous-v0": ("snocp.plants.envs.mountain_car", None, None),
}


def register_ids() -> None:
    """Register snocp's gymnasium ids that gymnasium does not know yet (no env module is imported)."""
    import gymnasium as gym

    for env_id, (module, cls, limit) in BUILTIN.items():
        if cls is not None and env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"{module}:{cls}", max_episode_steps=limit)


class _AfterGymnasium:
    """A meta-path finder that lets gymnasium's own loader import it, then registers snocp's ids
    (so ``import snocp`` then ``gymnasium.make("snocp/TwoLinkArm-v0")`` works without snocp
    importing gymnasium itself). It removes itself at gymnasium's import."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "gymnasium":
            return None
        _remove_hook()
        import importlib.util

        spec = importlib.util.find_spec(fullname)
        loader = getattr(spec, "loader", None)
        exec_module = getattr(loader, "exec_module", None)
        if exec_module is None:
            return spec

        def exec_and_register(module):
            exec_module(module)
            register_ids()

        try:
            loader.exec_module = exec_and_register
        except (AttributeError, TypeError):  # a loader that takes no attribute: snocp.plants.registry registers them
            pass
        return spec


_HOOK = _AfterGymnasium()


def _remove_hook() -> None:
    while _HOOK in sys.meta_path:
        sys.meta_path.remove(_HOOK)


def register_ids_with_gymnasium() -> None:
    """snocp's ids in gymnasium's registry: now if gymnasium is loaded, else when it is imported."""
    if "gymnasium" in sys.modules:
        register_ids()
    elif _HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _HOOK)


def _import_pybullet_quietly():
    """PyBullet prints its build time to stderr from C on import; once per process it would
    fill every log (and every worker's). Import it with the stderr descriptor muted."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


class _LazyPyBullet:
    """The ``pybullet`` module, imported (quietly) at its first attribute access; each attribute
    is then kept on this object, so later accesses cost what a module's do."""

    def __getattr__(self, name: str):
        value = getattr(_import_pybullet_quietly(), name)
        setattr(self, name, value)
        return value


pybullet = _LazyPyBullet()
