"""Run folders: every command writes one self-contained run, so runs never mix.

    <results>/<name>/runs/<YYYYmmdd-HHMMSS>-<command>/   metrics, tables, plots of that run only
    <results>/<name>/latest            -> the newest finished run of any command
    <results>/<name>/latest-<command>  -> the newest finished run of that command

A run is written under ``runs/.<id>.partial`` and renamed into place when complete, then the
pointers move (each an atomic symlink replace); an interrupted run leaves no folder a reader would
take as finished. Earlier runs are never touched. :func:`describe` is what each run records about
itself (the command, its overrides, the problem's hash, the versions).
"""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from snocp.util.artifacts import current_umask
from snocp.util.version import __version__


def problem_dir(results_dir: str | Path, name: str) -> Path:
    return Path(results_dir) / name


def latest(results_dir: str | Path, name: str, command: str | None = None) -> Path:
    """The newest finished run (of ``command``); may not exist."""
    return problem_dir(results_dir, name) / ("latest" if command is None else f"latest-{command}")


@contextmanager
def new_run(results_dir: str | Path, name: str, command: str) -> Iterator[Path]:
    """Yield a fresh folder for this run; publish it (rename, pointers) on success, remove it on failure."""
    runs = problem_dir(results_dir, name) / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_id, k = f"{stamp}-{command}", 1
    while (runs / run_id).exists() or (runs / f".{run_id}.partial").exists():
        k += 1
        run_id = f"{stamp}-{command}-{k}"
    partial = runs / f".{run_id}.partial"
    partial.mkdir()
    partial.chmod(0o777 & ~current_umask())
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    final = runs / run_id
    partial.rename(final)
    for pointer in ("latest", f"latest-{command}"):
        _point(problem_dir(results_dir, name) / pointer, Path("runs") / run_id)


def final_path(run_dir: Path) -> Path:
    """Where a partial run folder will be once published (for messages and metrics)."""
    name = run_dir.name
    if name.startswith(".") and name.endswith(".partial"):
        return run_dir.with_name(name[1 : -len(".partial")])
    return run_dir


def _point(link: Path, target: Path) -> None:
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    os.symlink(target, tmp)
    os.replace(tmp, link)


def describe(problem, command: str, overrides: dict) -> dict:
    """What a run records about itself: the command, its overrides, the problem and the versions."""
    import casadi

    versions = {"snocp": __version__, "casadi": casadi.__version__, "python": sys.version.split()[0]}
    for mod in ("torch", "gymnasium", "numpy"):
        m = sys.modules.get(mod)
        if m is not None:
            versions[mod] = getattr(m, "__version__", "?")
        else:  # not imported by this run (a cached run needs no torch)
            try:
                versions[mod] = importlib.metadata.version(mod)
            except importlib.metadata.PackageNotFoundError:
                pass
    sections = ("env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")
    return {
        "command": command,
        "problem_file": problem.path,
        "problem_hash": problem.section_hash(*sections),
        "overrides": {k: v for k, v in overrides.items() if v is not None},
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": versions,
    }


def header(info: dict) -> str:
    """One line for the printed table: which run produced it."""
    over = ", ".join(f"{k}={v}" for k, v in info["overrides"].items()) or "none"
    v = info["versions"]
    return (
        f"{info['command']} of {info['problem_file']} (problem {info['problem_hash']}); overrides: {over}; "
        f"snocp {v['snocp']}, casadi {v['casadi']}"
    )


def cache_line(cache: dict) -> str:
    """One line saying what a command reused from the cache and what it built."""
    return f"cache: reused {', '.join(cache['reused']) or 'nothing'}; built {', '.join(cache['built']) or 'nothing'}"
