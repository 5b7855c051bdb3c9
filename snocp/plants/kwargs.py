"""``env.kwargs`` checked against the env constructor's signature, before any work: the
keyword names, and each value as the keyword's annotation or default expects it."""

from __future__ import annotations

import difflib
import inspect
import math
import re
from typing import Any

from snocp.plants.constructor import signature
from snocp.plants.plant import Plant, PlantError
from snocp.util.errors import key_text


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
    sig = signature(plant.id)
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
            raise PlantError(f"env.kwargs.{key_text(key)}", f"expected a keyword name of {plant.id}, got {key!r}")
        if key not in params:
            if takes_any:
                out[key] = _check_value(key, value, None)
                continue
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(valid)})"
            raise PlantError(f"env.kwargs.{key}", f"unknown keyword of {plant.id}{hint}")
        out[key] = _check_value(key, value, _expected(params[key]))
    return out, limit
