"""Typed access to the mappings of a problem file (:class:`_Reader`), with one-line errors that name
the field, and the small value helpers of the messages."""

from __future__ import annotations

import difflib
import math
from typing import Any

from snocp.problem.schema import default
from snocp.util.errors import ConfigError, key_text

_SCHEMA = object()  # a reader's default default: the field's own, from the section's dataclass
_FIELD_OF_KEY = {"lambda": "lambda_", "import": "imports"}  # file keys that are not Python names


class _Reader:
    """Typed access to one mapping of the problem file, with errors that name the field.

    With ``schema`` (the section's dataclass), a key read without a default takes the field's
    default from the dataclass, and is required where the field has none; ``...`` as the
    default makes a key required. A default of None also admits an explicit null (None)."""

    def __init__(self, file: str, prefix: str, data: Any, allowed: tuple[str, ...], schema: type | None = None):
        self.file, self.prefix, self.schema = file, prefix, schema
        if not isinstance(data, dict):
            raise self.error("", f"expected a mapping, got {_show(data)}")
        self.data = data
        for key in data:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(allowed)})"
                raise self.error(key_text(key), f"unknown key{hint}")

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix and key else (self.prefix or key)

    def error(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.file}: {self.name(key)}: {msg}")

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def default(self, key: str) -> Any:
        """The schema's default of ``key`` as the file would write it (a tuple as a list), or
        ``...`` (required) without a schema or where the field has no default."""
        if self.schema is None:
            return ...
        v = default(self.schema, _FIELD_OF_KEY.get(key, key))
        return list(v) if isinstance(v, tuple) else v

    def _default(self, key: str, given: Any) -> Any:
        return self.default(key) if given is _SCHEMA else given

    def get(self, key: str, default: Any = _SCHEMA) -> Any:
        if key not in self.data:
            default = self._default(key, default)
            if default is ...:
                raise self.error(key, "required field is missing")
            return default
        return self.data[key]

    def section(self, key: str, allowed: tuple[str, ...], required: bool = True, schema: type | None = None) -> _Reader:
        if key not in self.data or (self.data[key] is None and not required):
            if required:
                raise self.error(key, "required section is missing")
            return _Reader(self.file, self.name(key), {}, allowed, schema)
        return _Reader(self.file, self.name(key), self.data[key], allowed, schema)

    def bool(self, key: str, default: Any = _SCHEMA) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {_show(v)}")
        return v

    def int(self, key: str, default: Any = _SCHEMA, minimum: int | None = None) -> int | None:
        default = self._default(key, default)
        v = self.get(key, default)
        if v is None and default is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {_show(v)}")
        if minimum is not None and v < minimum:
            what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise self.error(key, f"expected {what}, got {v}")
        return v

    def float(
        self,
        key: str,
        default: Any = _SCHEMA,
        minimum: float | None = None,
        positive: bool = False,
        maximum: float | None = None,
    ) -> float | None:
        default = self._default(key, default)
        raw = self.get(key, default)
        if raw is None and default is None:
            return None
        v = _number(raw)
        if v is None:
            raise self.error(key, f"expected a number, got {_show(raw)}")
        if not math.isfinite(v):
            raise self.error(key, f"expected a finite number, got {v}")
        if positive and v <= 0:
            raise self.error(key, f"expected a positive number, got {v}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"expected a number >= {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise self.error(key, f"expected a number <= {maximum}, got {v}")
        return v

    def str(self, key: str, default: Any = _SCHEMA, choices: tuple[str, ...] | None = None) -> str | None:
        default = self._default(key, default)
        v = self.get(key, default)
        if v is None and default is None:
            return None
        if not isinstance(v, str) or not v:
            raise self.error(key, f"expected a non-empty string, got {_show(v)}")
        if choices and v not in choices:
            close = difflib.get_close_matches(v, choices, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise self.error(key, f"expected one of {', '.join(choices)}, got {_show(v)}{hint}")
        return v

    def vector(
        self,
        key: str,
        length: int | None = None,
        default: Any = _SCHEMA,
        minimum: float | None = None,
        allow_inf: bool = False,
        null_entry: float | None = None,
    ) -> tuple | None:
        """A list of numbers; ``null_entry`` (e.g. -inf for a lower bound) replaces null entries."""
        default = self._default(key, default)
        v = self.get(key, default)
        if v is None and default is None:
            return None
        if not isinstance(v, (list, tuple)) or not v:
            raise self.error(key, f"expected a non-empty list of numbers, got {_show(v)}")
        out = []
        for i, item in enumerate(v):
            if item is None and null_entry is not None:
                out.append(null_entry)
                continue
            num = _number(item)
            if num is None:
                raise self.error(key, f"entry {i}: expected a number, got {_show(item)}")
            if math.isnan(num) or (math.isinf(num) and not allow_inf):
                raise self.error(key, f"entry {i}: expected a finite number, got {item}")
            if minimum is not None and num < minimum:
                raise self.error(key, f"entry {i}: expected a number >= {minimum}, got {num}")
            out.append(num)
        if length is not None and len(out) != length:
            raise self.error(key, f"expected {length} entries, got {len(out)}")
        return tuple(out)

    def indices(self, key: str, n: int) -> tuple | None:
        default = self._default(key, _SCHEMA)
        v = self.get(key, default)
        if v is None and default is None:
            return None
        if not isinstance(v, (list, tuple)):
            raise self.error(key, f"expected a list of state indices, got {_show(v)}")
        for item in v:
            if isinstance(item, bool) or not isinstance(item, int) or not 0 <= item < n:
                raise self.error(key, f"expected state indices in 0..{n - 1}, got {_show(item)}")
        if len(set(v)) != len(v):
            raise self.error(key, "indices must not repeat")
        return tuple(v)


def _number(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        try:
            return float(v)
        except OverflowError:  # an integer beyond any float: as good as infinite
            return math.inf if v > 0 else -math.inf
    if isinstance(v, float):
        return v
    if isinstance(v, str):  # YAML reads 1e-3 (no dot) as a string
        try:
            return float(v)
        except ValueError:
            return None
    return None


def _show(v: Any) -> str:
    text = repr(v) if not isinstance(v, (dict, list)) else type(v).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _check_bounds(r: _Reader, lo_key: str, hi_key: str, lo: tuple, hi: tuple) -> None:
    for i, (a, b) in enumerate(zip(lo, hi)):
        if a > b:
            raise r.error(hi_key, f"entry {i}: expected {lo_key} <= {hi_key}, got {a} > {b}")
