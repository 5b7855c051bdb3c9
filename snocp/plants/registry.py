"""The plant layer: one :class:`Plant` spec per gymnasium id, and making the env a problem names.

A plant is any gymnasium environment whose observation and action spaces are ``Box``es; the
observation is the model's state. What snocp needs beyond gymnasium lives in a ``Plant``,
registered with :func:`register_plant` (snocp's own plants are registered the same way, in
``snocp/plants/envs``). An id with no registered ``Plant`` gets the defaults: no state setter, labels
``x0, x1, ...``, no true dynamics (so no ``oracle`` mode).

The time step, in this order:

1. ``Plant.dt_kwarg`` set (snocp's own envs take ``dt=``): the problem's ``env.dt`` is passed to
   the constructor (default: the constructor's own default);
2. else the step the env declares as ``env.unwrapped.<Plant.dt_attribute>`` (``dt``, as
   gymnasium's Pendulum and MuJoCo envs do) or ``Plant.fixed_dt`` (an implicit step, e.g. the
   mountain car's 1); ``env.dt`` in the problem file may repeat it, a different value is an error;
3. else ``env.dt`` in the problem file is required.

The state-setter protocol: ``env.reset(seed=..., options={"state": x})`` starts the plant exactly
in state ``x`` (the observation returned equals ``x``). snocp's envs implement it
(``Plant.state_setter = True``); for another env, ``state_setter`` may be a function
``(env, x) -> None`` called after a plain reset. Without one, data collection and evaluation
start from the env's own seeded ``reset`` and start boxes in the problem file are rejected.

True dynamics (optional) are a continuous-time vector field ``vector_field(x, u)`` of CasADi
symbols and the plant's ``integrator`` over one step (``euler``, ``rk4``,
``semi_implicit_euler`` with ``substeps`` from the env's keyword of that name, or a function
``(f, x, u, dt, substeps) -> x_next``). :meth:`Plant.dynamics` turns them into a CasADi Function;
``oracle`` and ``analyze`` derive every true Jacobian from it with ``casadi.jacobian``.

snocp's own plants (``snocp.plants.envs.BUILTIN``) load on first use: importing this module registers
their gymnasium ids, and the registry imports a plant's module the first time it is asked about
its id (``get_plant``, ``registered_plants``, ``resolve``).
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import inspect
import math
import pickle
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from snocp.plants.envs import BUILTIN, register_ids
from snocp.problem.reader import _key_text

register_ids()  # snocp's own ids (gymnasium imports an env's module when it makes the env)


class PlantError(ValueError):
    """A plant that cannot be made as the problem asks; ``field`` names the problem-file field."""

    def __init__(self, field: str, message: str):
        super().__init__(" ".join(message.split("\n")).strip())  # an error is one line, whatever the user's text held
        self.field = field


# ----------------------------------------------------------------------------- integrators
def check_positive(**values) -> None:
    """For env constructors: ``name: expected a positive ...`` before any resource is taken (the
    plant layer reports it as ``env.kwargs.<name>``)."""
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name}: expected a positive {'integer' if isinstance(v, int) else 'number'}, got {v!r}")


def euler(f: Callable, x, u, dt: float, substeps: int = 1):
    h = dt / substeps
    for _ in range(substeps):
        x = x + h * f(x, u)
    return x


def rk4(f: Callable, x, u, dt: float, substeps: int = 1):
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def semi_implicit_euler(f: Callable, x, u, dt: float, substeps: int = 1):
    """PyBullet's integrator for states ordered (q_1, qd_1, q_2, qd_2, ...): velocities first,
    then positions with the new velocities."""
    import casadi as ca

    h = dt / substeps
    n = x.shape[0] // 2
    for _ in range(substeps):
        a = f(x, u)
        v = [x[2 * i + 1] + h * a[2 * i + 1] for i in range(n)]
        x = ca.vertcat(*[e for i in range(n) for e in (x[2 * i] + h * v[i], v[i])])
    return x


INTEGRATORS = {"euler": euler, "rk4": rk4, "semi_implicit_euler": semi_implicit_euler}


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Plant:
    """What snocp knows about one gymnasium id beyond gymnasium itself.

    Register one with :func:`register_plant`, e.g. ``snocp.register_plant(snocp.Plant(id="my/Env-v0",
    entry_point="my_env:MyEnv", dt_kwarg="dt", state_setter=True))`` in the file that ``env.import``
    names. The time step comes from ``dt_kwarg`` (the constructor takes it), else from the env's
    ``dt_attribute`` or ``fixed_dt``, else from the problem's ``env.dt``. ``state_setter``: True when
    ``env.reset(options={"state": x})`` starts the plant in ``x``, or a function ``(env, x) -> None``;
    without one, start boxes are rejected. ``vector_field(x, u)`` (CasADi symbols, continuous time)
    with its ``integrator`` gives the true dynamics that the ``oracle`` mode and ``snocp analyze`` use.
    The labels name the states and controls in plots and ``steps.csv``.
    """

    id: str
    entry_point: str | Callable | None = None  # registered with gymnasium if the id is not yet
    dt_kwarg: str | None = None  # constructor keyword taking the time step
    dt_attribute: str = "dt"  # env.unwrapped attribute declaring a fixed step
    fixed_dt: float | None = None  # an implicit fixed step the env does not declare
    time_unit: str = "s"  # axis label of plots ("step" for a discrete plant)
    state_labels: tuple = ()
    control_labels: tuple = ()
    state_setter: bool | Callable | None = None  # True: the reset(options={"state": x}) protocol
    wrapper: str | Callable | None = None  # applied to the made env (e.g. an adapter adding a state setter)
    vector_field: Callable | None = None  # (x, u) -> xdot in CasADi symbols, continuous time
    integrator: str | Callable = "euler"
    substeps_kwarg: str | None = None  # env keyword holding the integrator's substeps
    substeps: int = 1  # the integrator's substeps when no keyword holds them
    max_episode_steps: int | None = None  # gymnasium's TimeLimit when the id is registered here

    @property
    def has_dynamics(self) -> bool:
        return self.vector_field is not None

    @property
    def can_set_state(self) -> bool:
        return bool(self.state_setter)

    def labels(self, nx: int, nu: int) -> tuple[list[str], list[str]]:
        """State and control labels for plots and CSV columns (x0.., u0.. where none are given)."""
        xs = [self.state_labels[i] if i < len(self.state_labels) else f"x{i}" for i in range(nx)]
        us = [self.control_labels[i] if i < len(self.control_labels) else f"u{i}" for i in range(nu)]
        return xs, us

    def dynamics(self, nx: int, nu: int, dt: float | None = None, kwargs: dict | None = None):
        """(x, u) -> xdot as a CasADi Function: the continuous vector field (``dt`` None), or the
        plant's one-step map over ``dt`` as the difference quotient (x_next - x) / dt, which the
        OCP's explicit Euler step reproduces exactly."""
        import casadi as ca

        if self.vector_field is None:
            raise ValueError(f"{self.id}: no true dynamics registered (Plant.vector_field)")
        x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
        field_fn = ca.Function("f_field", [x, u], [self.vector_field(x, u)])
        if dt is None:
            return ca.Function("f_true", [x, u], [field_fn(x, u)], ["x", "u"], ["xdot"])
        step = INTEGRATORS[self.integrator] if isinstance(self.integrator, str) else self.integrator
        substeps = self.substeps
        if self.substeps_kwarg:
            substeps = int((kwargs or {}).get(self.substeps_kwarg, _default_kwargs(self).get(self.substeps_kwarg, 1)))
        x_next = step(field_fn, x, u, dt, substeps)
        return ca.Function("f_true", [x, u], [(x_next - x) / dt], ["x", "u"], ["xdot"])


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


# ----------------------------------------------------------------------------- user modules
def user_module_name(path: Path) -> str:
    """A stable module name for a file imported by path (the same in every worker process)."""
    digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:10]
    return f"snocp_user_{path.stem}_{digest}"


def import_module(spec: str, base_dir: str | Path | None = None):
    """Import a module by dotted name, or a ``.py`` file by path (relative to ``base_dir``)."""
    if spec.endswith(".py") or "/" in spec or "\\" in spec:
        path = Path(spec)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise ModuleNotFoundError(f"no such file {str(path)!r}")
        name = user_module_name(path)
        if name in sys.modules:
            return sys.modules[name]
        mspec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(mspec)
        sys.modules[name] = module
        try:
            mspec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        return module
    return importlib.import_module(spec)


def load_object(ref: str, base_dir: str | Path | None = None) -> Any:
    """``"module:name"`` or ``"path/to/file.py:name"`` -> the object."""
    module, sep, name = ref.rpartition(":")
    if not sep or not module or not name:
        raise ValueError(f"expected 'module:name', got {ref!r}")
    obj = import_module(module, base_dir)
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def import_user_modules(imports: tuple[str, ...], base_dir: str | Path | None) -> None:
    for spec in imports:
        import_module(spec, base_dir)


# ----------------------------------------------------------------------------- env construction
def env_constructor(env_id: str) -> Callable | None:
    """The class (or factory) gymnasium calls for ``env_id``."""
    entry = gym.registry[env_id].entry_point
    if callable(entry):
        return entry
    try:
        module, name = entry.split(":")
        return getattr(importlib.import_module(module), name)
    except Exception:  # noqa: BLE001 (an entry point gymnasium itself would fail on later)
        return None


def _signature(env_id: str) -> inspect.Signature | None:
    ctor = env_constructor(env_id)
    if ctor is None:
        return None
    try:
        return inspect.signature(ctor)
    except (TypeError, ValueError):
        return None


def _default_kwargs(plant: Plant) -> dict:
    sig = _signature(plant.id) if plant.id in gym.registry else None
    if sig is None:
        return {}
    out = {k: p.default for k, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}
    out.update(gym.registry[plant.id].kwargs or {})
    return out


def _expected(param: inspect.Parameter) -> type | None:
    """The type a keyword takes: its annotation where it is a plain type, else its default's type."""
    ann = param.annotation
    if isinstance(ann, str):
        parts = [a.strip() for a in ann.split("|")]
        if "list" in parts or "tuple" in parts:  # ``float | list``: one number, or one per entry
            return list
        ann = {"int": int, "float": float, "bool": bool, "str": str}.get(parts[0])
    if ann in (int, float, bool, str):
        return ann
    d = param.default
    if d is inspect.Parameter.empty or d is None:
        return None
    return type(d) if type(d) in (int, float, bool, str, list, tuple) else None


_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _yaml_number(v: Any) -> Any:
    """YAML 1.1 reads 15e-1 and 1e3 (exponent, no dot) as strings; as every other field, take them as numbers."""
    return float(v) if isinstance(v, str) and _EXPONENT.fullmatch(v.strip()) else v


def _check_value(key: str, value: Any, expected: type | None) -> Any:
    """``value`` as the keyword expects it, or a PlantError naming ``env.kwargs.<key>``."""
    where = f"env.kwargs.{key}"

    def bad(what: str) -> PlantError:
        shown = repr(value) if not isinstance(value, (dict, list)) else type(value).__name__
        return PlantError(where, f"expected {what}, got {shown}")

    def finite(v):
        if isinstance(v, float) and not math.isfinite(v):
            raise PlantError(where, f"expected a finite number, got {v}")
        return v

    value = _yaml_number(value)
    if isinstance(value, list):
        value = [_yaml_number(v) for v in value]
    if isinstance(value, float):
        finite(value)
    if expected is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if expected is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        return value
    if expected is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        try:
            return finite(float(value))
        except OverflowError:
            raise PlantError(where, "expected a finite number, got an integer beyond any float") from None
    if expected is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if expected in (list, tuple) and not isinstance(value, (list, tuple, int, float)):
        raise bad("a list of numbers")  # (a number stands for one per entry, as the chain's max_torque)
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            if isinstance(v, float) and not math.isfinite(v):
                raise PlantError(where, f"entry {i}: expected a finite number, got {v}")
    return value


def check_kwargs(plant: Plant, kwargs: dict) -> tuple[dict, int | None]:
    """Validate ``env.kwargs`` against the env constructor's signature, before any work.

    Returns (the kwargs for the constructor, ``max_episode_steps`` for gymnasium's TimeLimit).
    """
    kwargs = dict(kwargs)
    limit = kwargs.pop("max_episode_steps", None)
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise PlantError(
            "env.kwargs.max_episode_steps", f"expected a positive integer (gymnasium's TimeLimit), got {limit!r}"
        )
    if plant.dt_kwarg and plant.dt_kwarg in kwargs:
        raise PlantError(
            f"env.kwargs.{plant.dt_kwarg}",
            "set the time step as env.dt (it is passed to the env and used by the model)",
        )
    sig = _signature(plant.id)
    if sig is None:
        return kwargs, limit
    params = {
        k: p for k, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and k != "self"
    }
    takes_any = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
    valid = tuple(k for k in params if k not in (plant.dt_kwarg,)) + ("max_episode_steps",)
    out = {}
    for key, value in kwargs.items():
        if not isinstance(key, str) or not key.isidentifier():
            raise PlantError(f"env.kwargs.{_key_text(key)}", f"expected a keyword name of {plant.id}, got {key!r}")
        if key not in params:
            if takes_any:
                out[key] = _check_value(key, value, None)
                continue
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(valid)})"
            raise PlantError(f"env.kwargs.{key}", f"unknown keyword of {plant.id}{hint}")
        out[key] = _check_value(key, value, _expected(params[key]))
    return out, limit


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
    plant = get_plant(env_id)
    ctor_kwargs, limit = check_kwargs(plant, kwargs)
    if plant.dt_kwarg:
        if dt is None:
            dt = _default_kwargs(plant).get(plant.dt_kwarg)
            if not isinstance(dt, (int, float)):
                raise PlantError("env.dt", f"{env_id} takes its step as '{plant.dt_kwarg}': expected env.dt")
        ctor_kwargs[plant.dt_kwarg] = float(dt)
    setup = PlantSetup(plant, ctor_kwargs, limit, float(dt) if dt is not None else 1.0)
    try:
        env = setup.make()
    except PlantError:
        raise
    except Exception as exc:  # noqa: BLE001 (the env's own complaint, in one line)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # An env that names the keyword at fault ("substeps: expected ...") gets that field.
        named = [k for k in kwargs if msg.startswith(f"{k}:")]
        where = f"env.kwargs.{named[0]}" if named else ("env.kwargs" if kwargs else "env.id")
        raise PlantError(where, f"cannot make {env_id}: {type(exc).__name__}: {msg}") from None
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
    if not plant.dt_kwarg:
        if declared is not None:
            if dt is not None and not math.isclose(dt, declared, rel_tol=1e-9):
                where = f"env.unwrapped.{plant.dt_attribute}" if plant.fixed_dt is None else "its fixed step"
                raise PlantError(
                    "env.dt",
                    f"{env_id} declares its time step ({where} = {declared:g}); "
                    f"got {dt:g}: remove env.dt or make it {declared:g}",
                )
            dt = declared
        elif dt is None:
            raise PlantError(
                "env.dt",
                f"{env_id} declares no time step (no env.unwrapped.{plant.dt_attribute}): "
                "expected env.dt, the seconds per env step",
            )
    return replace(setup, dt=float(dt), nx=int(obs_space.shape[0]), nu=int(act_space.shape[0]))


def make_env(env_id: str, dt: float | None = None, kwargs: dict | None = None) -> gym.Env:
    """A plant made as a problem file with this ``env`` section would make it (checked the same way)."""
    return resolve(env_id, dt, dict(kwargs or {})).make()
