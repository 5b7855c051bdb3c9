"""A problem's plant, resolved (:func:`resolve`): the user's modules imported, the kwargs checked,
the env made once, the time step fixed (in the order :mod:`snocp.plants.plant` gives), and
:class:`PlantSetup`, what episodes make their env from (it travels to worker processes by id)."""

from __future__ import annotations

import difflib
import math
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from snocp.plants.constructor import default_kwargs
from snocp.plants.kwargs import check_kwargs
from snocp.plants.plant import Plant, PlantError
from snocp.plants.registry import _known, get_plant, register_plant, registered_plants
from snocp.util.user_code import import_module, load_object


def _declared_dt(env: gym.Env, plant: Plant) -> float | None:
    v = getattr(env.unwrapped, plant.dt_attribute, None)
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
        return float(v)
    return plant.fixed_dt


@dataclass(frozen=True)
class PlantSetup:
    """A problem's plant, resolved: what to call and the time step it runs at."""

    plant: Plant
    kwargs: dict = field(default_factory=dict)  # for the constructor (dt included where it takes one)
    max_episode_steps: int | None = None
    dt: float = 1.0
    nx: int = 0
    nu: int = 0

    def __reduce__(self):
        # By id: a worker process looks the Plant up in its own registry (after importing the
        # problem's user modules), so a Plant holding lambdas or local functions still travels.
        # The Plant and gymnasium's EnvSpec travel too where they pickle, for an id that a user's
        # script registered itself (a worker that does not know the id registers them).
        return (
            _setup_by_id,
            (
                self.plant.id,
                self.kwargs,
                self.max_episode_steps,
                self.dt,
                self.nx,
                self.nu,
                _portable(self.plant),
                _portable(gym.registry.get(self.plant.id)),
            ),
        )

    def make(self) -> gym.Env:
        """A fresh env; with a function state setter, wrapped so that the state-setter protocol holds."""
        extra = {} if self.max_episode_steps is None else {"max_episode_steps": self.max_episode_steps}
        env = gym.make(self.plant.id, **self.kwargs, **extra)
        wrapper = self.plant.wrapper
        if isinstance(wrapper, str):
            wrapper = load_object(wrapper)
        if wrapper is not None:
            env = wrapper(env)
        if callable(self.plant.state_setter):
            env = StateSetter(env, self.plant.state_setter)
        return env


def _portable(obj: Any) -> Any:
    """``obj`` if another process can unpickle it (picklable, nothing from ``__main__``), else None."""
    if obj is None:
        return None
    try:
        blob = pickle.dumps(obj)
    except Exception:  # noqa: BLE001 (lambdas, local classes: not portable)
        return None
    return None if b"__main__" in blob else obj


def _setup_by_id(
    env_id: str,
    kwargs: dict,
    max_episode_steps,
    dt: float,
    nx: int,
    nu: int,
    plant: Plant | None = None,
    env_spec: Any = None,
) -> PlantSetup:
    if env_id not in gym.registry and env_spec is not None:  # registered by the user's script
        gym.registry[env_id] = env_spec
    known = _known(env_id) or plant or Plant(id=env_id)
    return PlantSetup(known, kwargs, max_episode_steps, dt, nx, nu)


def defined_in_main(env_id: str) -> bool:
    """Whether gymnasium makes ``env_id`` from a class of the running script (``__main__``), which
    no other process can import."""
    spec = gym.registry.get(env_id)
    ep = getattr(spec, "entry_point", None)
    return (isinstance(ep, str) and ep.startswith("__main__:")) or getattr(ep, "__module__", "") == "__main__"


class StateSetter(gym.Wrapper):
    """The state-setter protocol over an env that can be put in a state by a function."""

    def __init__(self, env: gym.Env, setter: Callable):
        super().__init__(env)
        self._setter = setter

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        state = options.pop("state", None)
        obs, info = self.env.reset(seed=seed, options=options or None)
        if state is None:
            return obs, info
        out = self._setter(self.env, np.asarray(state, dtype=np.float64))
        return (np.asarray(state, dtype=self.observation_space.dtype) if out is None else out), info


def _import_user_code(env_id: str, imports: tuple[str, ...], base_dir, entry_point: str | None) -> None:
    """Import env.import's modules and register env.entry_point under ``env_id`` (when gymnasium lacks it)."""
    for spec in imports:
        try:
            import_module(spec, base_dir)
        except Exception as exc:  # noqa: BLE001 (any failure of the user's module is reported in one line)
            raise PlantError("env.import", f"cannot import {spec!r}: {type(exc).__name__}: {exc}") from None
    if entry_point is not None and env_id not in gym.registry:
        try:
            ctor = load_object(entry_point, base_dir)
        except Exception as exc:  # noqa: BLE001
            raise PlantError("env.entry_point", f"cannot load {entry_point!r}: {type(exc).__name__}: {exc}") from None
        gym.register(id=env_id, entry_point=ctor)


def _check_registered(env_id: str) -> None:
    """Make sure gymnasium knows ``env_id`` (a known plant's id registered again), else an env.id error."""
    plant = _known(env_id)
    if env_id not in gym.registry and plant is not None and plant.entry_point is not None:
        # its module registered it when first imported; gymnasium has since dropped the id (a
        # caller cleaned its registry) and a second import is cached, so register it again
        register_plant(plant)
    if env_id not in gym.registry:
        known = sorted(set(registered_plants()) | {k for k in gym.registry if "/" not in k or k.startswith("snocp/")})
        close = difflib.get_close_matches(env_id, known, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise PlantError(
            "env.id",
            f"{env_id!r} is not a registered gymnasium id{hint}; name the module that "
            "registers it in env.import, or give env.entry_point 'module:Class'",
        )


def _make_checked(setup: PlantSetup, env_id: str, kwargs: dict) -> gym.Env:
    """``setup.make()``, the env's own complaint turned into a PlantError naming the field at fault."""
    try:
        return setup.make()
    except PlantError:
        raise
    except Exception as exc:  # noqa: BLE001 (the env's own complaint, in one line)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # An env that names the keyword at fault ("substeps: expected ...") gets that field.
        named = [k for k in kwargs if msg.startswith(f"{k}:")]
        where = f"env.kwargs.{named[0]}" if named else ("env.kwargs" if kwargs else "env.id")
        raise PlantError(where, f"cannot make {env_id}: {type(exc).__name__}: {msg}") from None


def _spaces(env: gym.Env, env_id: str, plant: Plant) -> tuple[gym.spaces.Box, gym.spaces.Box, float | None]:
    """The env's observation and action spaces (1-D boxes) and the step it declares; closes the env."""
    try:
        obs_space, act_space = env.observation_space, env.action_space
        for what, space in (("observation", obs_space), ("action", act_space)):
            if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
                raise PlantError(
                    "env.id",
                    f"{env_id}: expected a 1-D Box {what} space, got {space}; "
                    "wrap the env so that its observation is the state (docs/own-system.md)",
                )
        declared = None if plant.dt_kwarg else _declared_dt(env, plant)
    finally:
        env.close()
    return obs_space, act_space, declared


def _declared_step(env_id: str, plant: Plant, dt: float | None, declared: float | None) -> float:
    """The step of a plant that takes none as a keyword: the one it declares (env.dt must agree), else env.dt."""
    if declared is not None:
        if dt is not None and not math.isclose(dt, declared, rel_tol=1e-9):
            where = f"env.unwrapped.{plant.dt_attribute}" if plant.fixed_dt is None else "its fixed step"
            raise PlantError(
                "env.dt",
                f"{env_id} declares its time step ({where} = {declared:g}); "
                f"got {dt:g}: remove env.dt or make it {declared:g}",
            )
        return declared
    if dt is None:
        raise PlantError(
            "env.dt",
            f"{env_id} declares no time step (no env.unwrapped.{plant.dt_attribute}): "
            "expected env.dt, the seconds per env step",
        )
    return dt


def resolve(
    env_id: str,
    dt: float | None,
    kwargs: dict,
    imports: tuple[str, ...] = (),
    base_dir: str | Path | None = None,
    entry_point: str | None = None,
) -> PlantSetup:
    """Import the user's modules, register ``entry_point``, check the kwargs, make the env once,
    and fix the time step (see the module docstring). Errors are PlantErrors naming the field."""
    _import_user_code(env_id, imports, base_dir, entry_point)
    _check_registered(env_id)
    plant = get_plant(env_id)
    ctor_kwargs, limit = check_kwargs(plant, kwargs)
    if plant.dt_kwarg:
        if dt is None:
            dt = default_kwargs(plant.id).get(plant.dt_kwarg)
            if not isinstance(dt, (int, float)):
                raise PlantError("env.dt", f"{env_id} takes its step as '{plant.dt_kwarg}': expected env.dt")
        ctor_kwargs[plant.dt_kwarg] = float(dt)
    setup = PlantSetup(plant, ctor_kwargs, limit, float(dt) if dt is not None else 1.0)
    obs_space, act_space, declared = _spaces(_make_checked(setup, env_id, kwargs), env_id, plant)
    if not plant.dt_kwarg:
        dt = _declared_step(env_id, plant, dt, declared)
    return replace(setup, dt=float(dt), nx=int(obs_space.shape[0]), nu=int(act_space.shape[0]))


def make_env(env_id: str, dt: float | None = None, kwargs: dict | None = None) -> gym.Env:
    """A plant made as a problem file with this ``env`` section would make it (checked the same way)."""
    return resolve(env_id, dt, dict(kwargs or {})).make()
