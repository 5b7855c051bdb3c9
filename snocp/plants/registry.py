"""The plant registry: gymnasium id -> :class:`~snocp.plants.plant.Plant`. snocp's own plants
(``snocp.plants.envs.BUILTIN``) load on first use: importing this module registers their
gymnasium ids, and the registry imports a plant's module the first time it is asked about its id
(``get_plant``, ``registered_plants``, ``resolve``)."""

from __future__ import annotations

import importlib

import gymnasium as gym

from snocp.plants.envs import BUILTIN, register_ids
from snocp.plants.plant import INTEGRATORS, Plant

register_ids()  # snocp's own ids (gymnasium imports an env's module when it makes the env)


_PLANTS: dict[str, Plant] = {}
# snocp's own plants not loaded yet (id -> module): each module is imported, and its PLANT
# registered, the first time the registry is asked about its id (snocp.plants.envs.BUILTIN).
_PENDING: dict[str, str] = {env_id: module for env_id, (module, _, _) in BUILTIN.items()}


def register_plant(plant: Plant) -> Plant:
    """Register ``plant`` (replacing an earlier spec of the same id) and, if it has an entry
    point and gymnasium does not know the id yet, register the id with gymnasium."""
    if plant.integrator not in INTEGRATORS and not callable(plant.integrator):
        raise ValueError(f"{plant.id}: integrator: expected one of {', '.join(INTEGRATORS)} or a function")
    _PENDING.pop(plant.id, None)  # a spec of one of snocp's ids replaces snocp's own
    _PLANTS[plant.id] = plant
    if plant.entry_point is not None and plant.id not in gym.registry:
        gym.register(id=plant.id, entry_point=plant.entry_point, max_episode_steps=plant.max_episode_steps)
    return plant


def _known(env_id: str) -> Plant | None:
    """The registered spec of ``env_id`` (one of snocp's own loaded now if it is one), or None."""
    module = _PENDING.get(env_id)
    if module is not None:
        plant = getattr(importlib.import_module(module), "PLANT", None)
        if plant is not None and env_id in _PENDING:  # (None: the module is being imported right now)
            register_plant(plant)
    return _PLANTS.get(env_id)


def get_plant(env_id: str) -> Plant:
    """The registered spec of ``env_id``, or the defaults for any other gymnasium id."""
    return _known(env_id) or Plant(id=env_id)


def registered_plants() -> tuple[str, ...]:
    for env_id in list(_PENDING):
        _known(env_id)
    return tuple(_PLANTS)
