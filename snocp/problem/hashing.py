"""The problem's hashes: what of a section dataclass goes into the cache keys of its artifacts."""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def hashed_fields(obj: Any) -> dict:
    """A config dataclass as the dict its cache keys are made of. Fields added later carry the
    metadata ``hash_if_set`` and count only when changed from their default, so the caches of
    problems that do not use them stay valid. Fields with ``own_hash`` (``data.aggregation``) are
    left out: what they make is cached under hashes of its own; so are fields ``unhashed``
    (``train.device``), which say where an artifact is made, not what it is."""

    return {
        f.name: getattr(obj, f.name)
        for f in dataclasses.fields(obj)
        if not f.metadata.get("own_hash")
        and not f.metadata.get("unhashed")
        and not (f.metadata.get("hash_if_set") and getattr(obj, f.name) == _field_default(f))
    }


def _field_default(f: dataclasses.Field) -> Any:
    """A dataclass field's default (a fresh value of its default_factory), or ``...`` if it has none."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "__dataclass_fields__"):
        return _jsonable(hashed_fields(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and math.isinf(obj):
        return "inf" if obj > 0 else "-inf"
    if callable(obj):  # a cost or entry point given in Python: named by where it lives
        return f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"
    return obj
