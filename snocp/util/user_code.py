"""Importing the user's code: a module by dotted name or a ``.py`` file by path, and
``"module:name"`` references (``env.import``, ``env.entry_point``, ``ocp.stage_cost``)."""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any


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
