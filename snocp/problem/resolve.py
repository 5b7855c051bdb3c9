"""What is checked on a parsed problem by running the user's code and the plant: the user's cost
is built once (:func:`check_cost`), the plant is made once (:func:`resolve_plant`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import gymnasium as gym

from snocp.data.logs import load_log
from snocp.plants.plant import PlantError
from snocp.plants.setup import resolve
from snocp.problem.cost import from_config
from snocp.problem.schema import Problem
from snocp.util.errors import ConfigError


def check_cost(problem: Problem, prefix: str = "") -> None:
    """Build the cost once, so that a user cost that cannot be imported or called fails here.
    ``prefix`` goes before the field names of the errors (the rounds' controller's ``ocp``:
    ``data.aggregation.controller.``)."""
    o = problem.ocp
    if o.stage_cost is None and o.terminal_cost is None:
        return
    field_name = prefix + ("ocp.terminal_cost" if o.stage_cost is None else "ocp.stage_cost")
    try:
        from_config(o, problem.task, problem.nx, problem.nu, problem.base_dir)
    except Exception as exc:  # noqa: BLE001 (the user's code: any failure, reported in one line)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if msg.startswith("ocp."):
            raise ConfigError(f"{problem.path}: {prefix}{msg}") from None
        ref = o.stage_cost if o.stage_cost is not None else o.terminal_cost
        shown = ref if isinstance(ref, str) else getattr(ref, "__name__", repr(ref))
        raise ConfigError(f"{problem.path}: {field_name}: cannot load {shown!r}: {type(exc).__name__}: {msg}") from None


def resolve_plant(problem: Problem) -> Problem:
    """Make the problem's plant once and check it against the problem (snocp.plants.setup.resolve): the
    time step, the kwargs, the state and control dimensions, and start boxes against a state
    setter. Without a plant (``data.source`` and no ``env.id``) only the time step is settled."""
    shown, env = problem.path, problem.env
    if env.id is None:
        dt = env.dt
        if dt is None:
            try:
                dt = load_log(
                    Path(problem.base_dir) / problem.data.source,
                    nx=problem.nx,
                    nu=problem.nu,
                    state_columns=problem.data.state_columns,
                    control_columns=problem.data.control_columns,
                ).meta["dt"]
            except ConfigError as exc:  # the log's own complaint, under the field that names the log
                raise ConfigError(f"{shown}: data.source: {exc}") from None
        problem = dataclasses.replace(problem, env=dataclasses.replace(env, dt=float(dt)))
        _check_hold_time(problem)
        return problem
    try:
        setup = resolve(env.id, env.dt, env.kwargs, env.imports, problem.base_dir, env.entry_point)
    except PlantError as exc:
        raise ConfigError(f"{shown}: {exc.field}: {exc}") from None
    if setup.nx != problem.nx:
        raise ConfigError(
            f"{shown}: task.goal_state: expected {setup.nx} entries (the env's observation), got {problem.nx}"
        )
    if setup.nu != problem.nu:
        raise ConfigError(f"{shown}: ocp.u_lower: expected {setup.nu} entries (the env's action), got {problem.nu}")
    spec = gym.registry.get(env.id)
    limit = setup.max_episode_steps or getattr(spec, "max_episode_steps", None)
    if limit is not None:  # gymnasium's TimeLimit would end every episode early, silently
        agg = problem.data.aggregation
        for where, steps in (
            ("evaluation.steps", problem.evaluation.steps),
            ("data.aggregation.steps", agg.steps if agg is not None else None),
        ):
            if steps is not None and steps > limit:
                raise ConfigError(
                    f"{shown}: {where}: expected at most {limit} (the env's max_episode_steps: "
                    "raise it in env.kwargs), "
                    f"got {steps}"
                )
    if not setup.plant.can_set_state:
        for section, key in (("data", "start_low"), ("evaluation", "start_low")):
            if getattr(getattr(problem, section), key) is not None:
                raise ConfigError(
                    f"{shown}: {section}.{key}: {env.id} has no state setter (no Plant.state_setter, "
                    "see docs/own-system.md), so episodes start from the env's own seeded reset; "
                    "remove the start box"
                )
        if problem.data.probes is not None:
            raise ConfigError(
                f"{shown}: data.probes: {env.id} has no state setter (no Plant.state_setter, see "
                "docs/own-system.md), so the plant cannot be put in a probe's state; remove data.probes"
            )
    problem = dataclasses.replace(problem, env=dataclasses.replace(env, dt=setup.dt), plant=setup)
    _check_hold_time(problem)
    return problem


def _check_hold_time(problem: Problem) -> None:
    ev = problem.evaluation
    if ev.success.kind == "hold" and ev.success.hold_time > ev.steps * problem.env.dt:
        raise ConfigError(
            f"{problem.path}: evaluation.success.hold_time: expected at most the episode length "
            f"evaluation.steps * env.dt = {ev.steps * problem.env.dt:g} s, got {ev.success.hold_time:g}"
        )
