"""The problem layer: the problem-file schema and its validation.

A problem file is YAML with the sections ``env``, ``data``, ``model``, ``train``, ``ocp``,
``structured``, ``task``, ``evaluation`` and ``mppi`` (see ``docs/pipeline.md``). ``load_problem``
returns a frozen :class:`Problem`; every error is a :class:`ConfigError` whose message is one
line naming the file and the field, e.g. ``problems/x.yaml: ocp.horizon: expected a positive
integer, got -3``.

The modules import one way: ``hashing`` <- ``schema`` (the section dataclasses, their defaults)
<- ``reader`` (typed reads with one-line errors) <- ``solver_options`` (IPOPT's, fatrop's, HPIPM's)
<- ``learning_sections``, ``control_sections`` (one parser per section) <- ``load`` (files and
mappings), which also uses ``resolve`` (the user's cost and the plant, on a parsed problem; it
imports ``schema`` only).
"""

from snocp.problem.hashing import hashed_fields
from snocp.problem.load import SECTIONS, load_problem, problem_from_dict, read_yaml
from snocp.problem.resolve import check_cost, resolve_plant
from snocp.problem.schema import (
    ACTIVATIONS,
    FALLBACK_TANGENTS,
    FD_IPOPT,
    FD_METHODS,
    HPIPM_MODES,
    HPIPM_OPTIONS,
    LQR_TERMINAL,
    MODES,
    MPPI_VARIANT_KEYS,
    MPPI_VARIANTS,
    NLP_SOLVERS,
    PRECISIONS,
    QP_SOLVERS,
    SELECT,
    STRUCTURED_METHODS,
    SUCCESS_KINDS,
    AggregationConfig,
    DataConfig,
    EnvConfig,
    EvaluationConfig,
    ModelConfig,
    MPPIConfig,
    OCPConfig,
    PlanConfig,
    ProbeConfig,
    Problem,
    RoundsController,
    StructuredConfig,
    SuccessConfig,
    TaskConfig,
    TrainConfig,
    default,
    kmppi_support_pts,
)
from snocp.util.errors import ConfigError

__all__ = [
    "ACTIVATIONS",
    "FALLBACK_TANGENTS",
    "FD_IPOPT",
    "FD_METHODS",
    "HPIPM_MODES",
    "HPIPM_OPTIONS",
    "LQR_TERMINAL",
    "MODES",
    "MPPI_VARIANT_KEYS",
    "MPPI_VARIANTS",
    "NLP_SOLVERS",
    "PRECISIONS",
    "QP_SOLVERS",
    "SECTIONS",
    "SELECT",
    "STRUCTURED_METHODS",
    "SUCCESS_KINDS",
    "AggregationConfig",
    "ConfigError",
    "DataConfig",
    "EnvConfig",
    "EvaluationConfig",
    "MPPIConfig",
    "ModelConfig",
    "OCPConfig",
    "PlanConfig",
    "ProbeConfig",
    "Problem",
    "RoundsController",
    "StructuredConfig",
    "SuccessConfig",
    "TaskConfig",
    "TrainConfig",
    "check_cost",
    "default",
    "hashed_fields",
    "kmppi_support_pts",
    "load_problem",
    "problem_from_dict",
    "read_yaml",
    "resolve_plant",
]
