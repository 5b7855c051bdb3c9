"""What gymnasium calls for an id: the constructor, its signature and its keyword defaults."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable

import gymnasium as gym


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


def signature(env_id: str) -> inspect.Signature | None:
    ctor = env_constructor(env_id)
    if ctor is None:
        return None
    try:
        return inspect.signature(ctor)
    except (TypeError, ValueError):
        return None


def default_kwargs(env_id: str) -> dict:
    """The constructor's keyword defaults of ``env_id``, with the kwargs its registration adds."""
    sig = signature(env_id) if env_id in gym.registry else None
    if sig is None:
        return {}
    out = {k: p.default for k, p in sig.parameters.items() if p.default is not inspect.Parameter.empty}
    out.update(gym.registry[env_id].kwargs or {})
    return out
