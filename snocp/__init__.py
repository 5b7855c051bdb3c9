"""snocp: optimal control with learned, structured neural dynamics xdot = A(x,u) x + B(x,u) u.

The package is in layers, each importing only those below it (docs/architecture.md)::

    snocp.cli       the ``snocp`` command
    snocp.runs      solve, compare, analyze: the artifact cache, aggregation, episodes, reports
    snocp.control   the OCP, its NLP, the HPIPM QP, the structured SQP, MPPI, the mode factory
    snocp.model     the network, its training, members, the CasADi export
    snocp.problem   the problem file: schema, reader, the cost, the modes' vocabulary
    snocp.data      datasets from a plant or a log
    snocp.plants    the plant registry and snocp's own envs
    snocp.util      artifact files, progress, interrupts, errors

The Python route, as the YAML one::

    problem = snocp.load_problem("problems/arm_reach.yaml")          # or a mapping of its sections
    metrics = snocp.solve(problem)                                    # what metrics.json holds
    ctrl = snocp.load_controller(problem, mode="structured")          # obs -> action

The names below load on first use: importing snocp imports neither gymnasium, PyBullet, CasADi
nor torch (snocp's gymnasium ids are registered when gymnasium is imported).
"""

import importlib as _importlib
import os as _os

import numpy as _numpy  # noqa: F401  (loaded first, so its own BLAS keeps its thread count)

# CasADi's BLAS (its own OpenBLAS, loaded with the first IPOPT, HPIPM or batched network call)
# at one thread, in this process as in the episode workers: the same rounding whatever the
# worker count (a second thread changes the sums' order), and the workers already fill the cores.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from snocp.plants.envs import register_ids_with_gymnasium as _register_ids  # noqa: E402
from snocp.util.version import __version__ as __version__  # noqa: E402

_register_ids()  # snocp's gymnasium ids: now, or when gymnasium is imported

_NAMES = {
    "ConfigError": "snocp.util.errors",
    "Problem": "snocp.problem.schema",
    "load_problem": "snocp.problem.load",
    "solve": "snocp.runs.solve",
    "load_controller": "snocp.runs.pipeline",
    "Plant": "snocp.plants.plant",
    "get_plant": "snocp.plants.registry",
    "register_plant": "snocp.plants.registry",
    "Cost": "snocp.problem.cost",
}
_PACKAGES = ("cli", "control", "data", "model", "plants", "problem", "runs", "util")


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(_importlib.import_module(_NAMES[name]), name)
    if name in _PACKAGES:
        return _importlib.import_module(f"snocp.{name}")
    raise AttributeError(f"module 'snocp' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_NAMES) | set(_PACKAGES))


__all__ = sorted([*_NAMES, "__version__"])
