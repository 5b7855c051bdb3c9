"""snocp: optimal control with learned, structured neural dynamics xdot = A(x,u) x + B(x,u) u.

Pipeline: collect (data, logs) -> train (train) -> export (export) -> solve (ocp, mpc) -> evaluate.
snocp's own plants (``snocp.plants.envs``) are in the plant registry (``snocp.plants.registry``), the same one a
user's ``register_plant`` adds to; they load on first use, so importing snocp imports neither
gymnasium nor PyBullet (their gymnasium ids are registered when gymnasium is imported), nor
CasADi until ``Cost`` or a problem's solve needs it.

The Python route, as the YAML one::

    problem = snocp.problem({...the sections of a problem file...})   # or snocp.load_problem(path)
    metrics = snocp.solve(problem)                                     # what metrics.json holds
    ctrl = snocp.load_controller(problem, mode="structured")           # obs -> action
"""

import os as _os

import numpy as _numpy  # noqa: F401  (loaded first, so its own BLAS keeps its thread count)

# CasADi's BLAS (its own OpenBLAS, loaded with the first IPOPT, HPIPM or batched network call)
# at one thread, in this process as in the episode workers: the same rounding whatever the
# worker count (a second thread changes the sums' order), and the workers already fill the cores.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from snocp.plants import envs as _envs  # noqa: E402
from snocp.problem import ConfigError, Problem, load_problem  # noqa: E402
from snocp.problem.load import problem  # noqa: E402  (the attribute snocp.problem: this function)

__version__ = "0.18.0"

_envs.register_ids_with_gymnasium()  # snocp's gymnasium ids: now, or when gymnasium is imported
# Imported on first use: the plant registry (gymnasium with it) and the cost (CasADi with it).
_LAZY = {
    "Plant": "snocp.plants.registry",
    "get_plant": "snocp.plants.registry",
    "register_plant": "snocp.plants.registry",
    "Cost": "snocp.problem.cost",
}


def __getattr__(name: str):
    import importlib

    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in ("plants", "cost"):  # as before, when importing snocp imported them
        return importlib.import_module(f"snocp.{name}")
    raise AttributeError(f"module 'snocp' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


def solve(problem: Problem | str, results_dir: str = "results", **kwargs) -> dict:
    """Build what the problem needs, run its modes on its episodes, write the results; return the
    metrics (the content of ``<results_dir>/<name>/metrics.json``). Keywords as ``snocp solve``:
    ``force``, ``goal``, ``episodes``, ``modes``, ``progress``, ``workers``."""
    from snocp.runs.solve import solve as _solve

    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    return _solve(problem, results_dir, **kwargs)


def load_controller(problem: Problem | str, mode: str = "structured", **kwargs):
    """Build (or load from cache) everything a problem needs and return an MPC controller."""
    from snocp.control.factory import load_controller as _load

    return _load(problem, mode=mode, **kwargs)


__all__ = [
    "Cost",
    "ConfigError",
    "Plant",
    "Problem",
    "get_plant",
    "load_controller",
    "load_problem",
    "problem",
    "register_plant",
    "solve",
    "__version__",
]
