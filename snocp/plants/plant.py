"""A plant: one :class:`Plant` spec per gymnasium id (what snocp needs beyond gymnasium), and
the integrators of its true dynamics.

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

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass

from snocp.plants.constructor import default_kwargs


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


def rk4_floats(f: Callable, x: list, u, dt: float, substeps: int = 1) -> list:
    """``rk4`` entry by entry on a list of Python floats, ``f(x, u)`` a sequence of floats: the
    same arithmetic in the same order, so the same numbers as on numpy arrays, without numpy's
    per-call cost on a handful of entries (an env's step)."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f([xi + h / 2 * ki for xi, ki in zip(x, k1)], u)
        k3 = f([xi + h / 2 * ki for xi, ki in zip(x, k2)], u)
        k4 = f([xi + h * ki for xi, ki in zip(x, k3)], u)
        x = [xi + h / 6 * (q1 + 2 * q2 + 2 * q3 + q4) for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4)]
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
    # (x, u) -> xdot in CasADi symbols, continuous time; or (x, u, kwargs) for a plant whose
    # equations depend on its env kwargs (the constructor's defaults updated by env.kwargs)
    vector_field: Callable | None = None
    integrator: str | Callable = "euler"
    substeps_kwarg: str | None = None  # env keyword holding the integrator's substeps
    substeps: int = 1  # the integrator's substeps when no keyword holds them
    max_episode_steps: int | None = None  # gymnasium's TimeLimit when the id is registered here
    # (state index, value, label) of a success the env signals by terminating, drawn in the plots
    success_marks: tuple = ()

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
        env_kwargs = {**default_kwargs(self.id), **(kwargs or {})}
        xdot = self.vector_field(x, u, env_kwargs) if _takes_kwargs(self.vector_field) else self.vector_field(x, u)
        field_fn = ca.Function("f_field", [x, u], [xdot])
        if dt is None:
            return ca.Function("f_true", [x, u], [field_fn(x, u)], ["x", "u"], ["xdot"])
        step = INTEGRATORS[self.integrator] if isinstance(self.integrator, str) else self.integrator
        substeps = self.substeps
        if self.substeps_kwarg:
            substeps = int(env_kwargs.get(self.substeps_kwarg, 1))
        x_next = step(field_fn, x, u, dt, substeps)
        return ca.Function("f_true", [x, u], [(x_next - x) / dt], ["x", "u"], ["xdot"])


def _takes_kwargs(vector_field: Callable) -> bool:
    """Whether ``vector_field`` takes the env kwargs as a third argument."""
    try:
        params = inspect.signature(vector_field).parameters.values()
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 3 or any(p.kind == p.VAR_POSITIONAL for p in params)
