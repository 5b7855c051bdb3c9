"""The problem-file schema and its validation, in one place.

A problem file is YAML with the sections ``env``, ``data``, ``model``, ``train``, ``ocp``,
``structured``, ``task``, ``evaluation`` and ``mppi`` (see ``docs/pipeline.md``). ``load_problem``
returns a frozen :class:`Problem`; every error is a :class:`ConfigError` whose message is one
line naming the file and the field, e.g. ``problems/x.yaml: ocp.horizon: expected a positive
integer, got -3``.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from snocp.modes import MODE_NAMES as MODES  # noqa: E402  (the one table of modes)

ACTIVATIONS = ("tanh", "relu", "softplus", "sigmoid")
LQR_TERMINAL = "lqr"  # ocp.Q_terminal: P of the LQR of the model linearised at the goal (api.terminal_weight)
SUCCESS_KINDS = ("final_state", "hold", "terminated")
STRUCTURED_METHODS = ("ltv", "nlp")
QP_SOLVERS = ("ipopt", "hpipm")
FALLBACK_TANGENTS = ("exact", "lagged")  # structured.fallback_tangent (snocp.mpc.LTVController)
NLP_SOLVERS = ("ipopt", "fatrop")
HPIPM_OPTIONS = (
    "mode",
    "mu0",
    "alpha_min",
    "res_g_max",
    "res_b_max",
    "res_d_max",
    "res_m_max",
    "iter_max",
    "stat_max",
    "pred_corr",
    "cond_pred_corr",
    "itref_pred_max",
    "itref_corr_max",
    "reg_prim",
    "lq_fact",
    "lam_min",
    "t_min",
    "warm_start",
    "abs_form",
    "comp_dual_sol",
    "comp_res_exit",
)
HPIPM_MODES = ("speed_abs", "speed", "balance", "robust")
MPPI_VARIANTS = ("mppi", "smppi", "kmppi")  # plain, smooth (noise on the rate), kernel-interpolated
MPPI_VARIANT_KEYS = {"smppi": ("w_action_seq_cost", "delta_t"), "kmppi": ("num_support_pts", "kernel_sigma")}
PRECISIONS = ("float64", "float32")  # train.precision
# The fd mode's quasi-Newton Hessian (finite differences give first derivatives only). SR1 with
# 20 pairs instead of IPOPT's BFGS with 6: on the cart-pole 11 iterations instead of 24, 413 ms
# per step instead of 672, and the exact-Hessian swing-up (cost 1489, BFGS 2886; docs/results.md).
FD_METHODS = ("forward", "backward", "central", "smoothing")  # CasADi's fd_method values
FD_IPOPT = {
    "hessian_approximation": "limited-memory",
    "limited_memory_update_type": "sr1",
    "limited_memory_max_history": 20,
}


class ConfigError(ValueError):
    """A problem file that cannot be used; the message is one line for the user."""


# ----------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class EnvConfig:
    id: str | None  # None: no plant (a model learned from a log only)
    dt: float | None  # None until resolved from the env (see snocp.plants)
    kwargs: dict = field(default_factory=dict)
    imports: tuple = field(default=(), metadata={"hash_if_set": True})  # modules imported first
    entry_point: str | None = field(default=None, metadata={"hash_if_set": True})
    state_labels: tuple = field(default=(), metadata={"hash_if_set": True})
    control_labels: tuple = field(default=(), metadata={"hash_if_set": True})


@dataclass(frozen=True)
class AggregationConfig:
    """``data.aggregation``: rounds of closed-loop data after the random-control data (snocp.aggregate)."""

    rounds: int = 3  # closed-loop rounds, each: episodes -> add the data -> retrain -> export
    episodes: int = 10  # structured-mode MPC episodes per round
    steps: int | None = None  # steps per episode; None = evaluation.steps
    noise: float = 0.1  # exploration: Gaussian std on each applied control, in half-ranges of its box
    quiet_steps: int = 0  # the last steps of each episode without noise (it settles; success is judged)
    epochs: int | None = None  # retraining epochs per round (from the previous weights); None = train.epochs
    seed: int = 1000  # round r draws starts, goals and noise from seed + r (never evaluation.seed)
    lr: float | None = field(default=None, metadata={"hash_if_set": True})  # retraining Adam rate; None = train.lr
    # the retraining's multi-step loss horizon (train.rollout_steps); None = train.rollout_steps
    rollout_steps: int | None = field(default=None, metadata={"hash_if_set": True})
    # Which model the problem uses: "last" (the last round's) or "best": the one whose closed loop
    # did best (the next round's episodes; for the last round's, one more batch of episodes run
    # only to measure it). Not in the rounds' hash: it picks among them.
    select: str = "last"
    # Each closed-loop sample is drawn this many times per retraining epoch (1: as often as a random-
    # control one): the rounds' data is a few per cent of the samples but is where the MPC drives
    repeat: int = field(default=1, metadata={"hash_if_set": True})


SELECT = ("last", "best")


@dataclass(frozen=True)
class ProbeConfig:
    """``data.probes``: one-step transitions from states drawn uniformly in a box (the plant set to
    each state, one control drawn in the action box, one step): data where random rollouts do
    not go, e.g. at rest across the whole range of angles (a rollout of random controls leaves rest
    at once)."""

    samples: int
    state_low: tuple
    state_high: tuple
    seed: int = 1
    # The controls: uniform in the action box shrunk about its centre to this fraction of its
    # half-width (1: the whole box; 0: the centre, e.g. no torque, so a probe at rest shows the drift)
    control_scale: float = 1.0


@dataclass(frozen=True)
class DataConfig:
    trajectories: int = 500
    max_steps: int = 500
    seed: int = 0
    start_low: tuple | None = None
    start_high: tuple | None = None
    hold_steps: int = field(default=1, metadata={"hash_if_set": True})  # each random control held this many steps
    # Amplitudes of the random controls, in fractions of the control box's half-width about its
    # centre: trajectory i uses control_scales[i % len]. None = (1.0,), the whole box.
    control_scales: tuple | None = field(default=None, metadata={"hash_if_set": True})
    source: str | None = field(default=None, metadata={"hash_if_set": True})  # a log file instead of collection
    state_columns: tuple | None = field(default=None, metadata={"hash_if_set": True})  # CSV column names
    control_columns: tuple | None = field(default=None, metadata={"hash_if_set": True})
    probes: ProbeConfig | None = field(default=None, metadata={"hash_if_set": True})  # added to the collected data
    # Not in the data's (or the model's) hash: each round is an artifact keyed by a hash of its own
    # (snocp.aggregate), so the random-control data and first model stay shared with and without it.
    aggregation: AggregationConfig | None = field(default=None, metadata={"own_hash": True})


@dataclass(frozen=True)
class ModelConfig:
    hidden: tuple = (64, 64)
    activation: str = "tanh"
    state_offset: tuple | None = None  # x_o in xdot = A (x - x_o) + B u; None = zeros (the paper's form);
    # a problem file without the key gets task.goal_state
    control_affine: bool = False  # True: the subnets read x only, so B = df/du exactly
    # State entries whose x - x_o is wrapped to [-pi, pi) (model.wrap_offset: task.angle_indices):
    # an angle a full turn from x_o (the same upright, reached by swinging the other way) has no
    # offset, so A is a local secant there too. In the model hash only when set.
    wrap_indices: tuple = field(default=(), metadata={"hash_if_set": True})
    # K > 1: K structured nets from their own random initialisations, each fitted with its own loss;
    # the model is their mean, one structured net of K times the width (snocp.model.EnsembleDynamics)
    ensemble: int = field(default=1, metadata={"hash_if_set": True})
    # True: the subnets learn A, B around the least-squares linear model, on standardized inputs
    # (snocp.model.linear_normalization); folded into a plain net for the export
    normalize: bool = field(default=False, metadata={"hash_if_set": True})
    # State entries whose columns of A are zero: the drift does not grow with their offset (a
    # mechanism without gravity or springs: at rest, whatever its angles, it stays at rest). A
    # structural prior of grey-box identification; with ``normalize`` (snocp.model.linear_normalization)
    zero_A_columns: tuple = field(default=(), metadata={"hash_if_set": True})


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    val_fraction: float = 0.5
    seed: int = 0
    threads: int = 1
    normalize_loss: bool = field(default=False, metadata={"hash_if_set": True})  # error / std of each xdot entry
    # w in w * mean(||df/dx - A||_F^2 + ||df/du - B||_F^2): pulls A, B toward the model's own Jacobian
    jacobian_weight: float = field(default=0.0, metadata={"hash_if_set": True})
    # H > 1: add the multi-step (rollout) prediction loss over H Euler steps of the model
    # (snocp.train.rollout_loss), times rollout_weight; 1 = the one-step loss only (the paper's)
    rollout_steps: int = field(default=1, metadata={"hash_if_set": True})
    rollout_weight: float = field(default=1.0, metadata={"hash_if_set": True})
    # w > 0: add w * the one-step error in control space (snocp.train.control_loss) on the xdot rows
    # control_loss_rows (one per control, e.g. the accelerations), so that directions in which the
    # controls barely move the system are fit as closely as the others
    control_loss_weight: float = field(default=0.0, metadata={"hash_if_set": True})
    control_loss_rows: tuple | None = field(default=None, metadata={"hash_if_set": True})
    # A number: Adam's rate decays from lr to lr_final over each fit's epochs on a half cosine
    # (the last epoch at lr_final); None = the constant lr (snocp.train.epoch_lr)
    lr_final: float | None = field(default=None, metadata={"hash_if_set": True})
    # Decoupled weight decay (AdamW) of every weight, per step lr * weight_decay. With
    # model.normalize the zero net is the least-squares linear model, so the decay pulls A, B
    # toward it; 0 = plain Adam (snocp.train.fit)
    weight_decay: float = field(default=0.0, metadata={"hash_if_set": True})
    # The floating-point type of the training ("float64" | "float32"): float32 fits about twice as
    # fast on a CPU; the checkpoint is float64 either way (the export and the MPC always are)
    precision: str = field(default="float64", metadata={"hash_if_set": True})
    # K > 1: K models fitted independently, with the seeds seed, seed + 1, ..., each its own initial
    # weights, batches and train/validation split, and averaged into one structured net (snocp.members)
    members: int = field(default=1, metadata={"hash_if_set": True})
    processes: int = 1  # processes that fit the members side by side (not in the hash: same result)


@dataclass(frozen=True)
class PlanConfig:
    """``ocp.plan``: at an episode's first step (and every ``replan_every`` steps), one plan over
    the rest of the episode (the same mode's solver, converged), which the receding-horizon OCP
    then tracks node by node (snocp.plan, snocp.mpc): a short horizon that follows a long plan
    instead of heading straight for the goal."""

    steps: int | None = None  # nodes of the plan; None = the episode's steps (evaluation.steps)
    iterations: int = 40  # SQP iterations of the plan (the SQP modes; IPOPT: ocp.ipopt)
    # plan again (the rest of the episode) every this many steps; None = once
    replan_every: int | None = field(default=None, metadata={"hash_if_set": True})
    Q: tuple | None = None  # the plan's weights (the built-in cost); None = ocp.Q, ocp.R, ocp.Q_terminal
    R: tuple | None = None
    Q_terminal: tuple | None = None
    # the tracker's stage cost on u - u_plan (the plan's controls as feed-forward) instead of on u
    track_controls: bool = field(default=False, metadata={"hash_if_set": True})


@dataclass(frozen=True)
class OCPConfig:
    horizon: int
    Q: tuple
    R: tuple
    Q_terminal: tuple | str  # a diagonal, or LQR_TERMINAL (api.terminal_weight)
    x_lower: tuple
    x_upper: tuple
    u_lower: tuple
    u_upper: tuple
    ipopt: dict = field(default_factory=dict)
    soft_bound_weight: float = 0.0
    fd_ipopt: dict = field(default_factory=lambda: dict(FD_IPOPT))  # the fd mode's IPOPT options over ipopt
    fd_method: str = "forward"  # CasADi's finite-difference scheme for the fd and fd_sqp modes
    wrap_angles: bool = field(default=False, metadata={"hash_if_set": True})  # task.angle_indices errors wrapped
    stage_cost: Any = field(default=None, metadata={"hash_if_set": True})  # "module:function" or a callable
    terminal_cost: Any = field(default=None, metadata={"hash_if_set": True})
    solver: str = field(default="ipopt", metadata={"hash_if_set": True})  # the nonlinear NLP's: ipopt | fatrop
    fatrop: dict = field(default_factory=dict, metadata={"hash_if_set": True})  # fatrop's options
    plan: PlanConfig | None = field(default=None, metadata={"hash_if_set": True})  # plan the episode, then track


@dataclass(frozen=True)
class StructuredConfig:
    method: str = "ltv"
    sqp_iterations: int = 2
    proximal_weight: float = 0.0
    step_tolerance: float = 1e-4
    first_iterations: int | None = None
    line_search: bool = True
    ipopt: dict | None = None  # IPOPT options for the LTV QPs (default: ocp.ipopt)
    exact_fallback: bool = True  # a stalled SQP on A, B finishes its MPC step on the exact tangent
    stall_ratio: float = 0.5  # stalled: line search failed, or step > stall_ratio * previous step
    fallback_hold: int = 5  # after a stall, this many MPC steps start on the exact tangent
    fallback_hold_max: int | None = None  # each stall in a row doubles the hold, up to this (None: no doubling)
    # The fallback's QP Jacobian: "exact" J at every iterate, or "lagged": A, B plus J - [A B] taken
    # where J was last evaluated (again at every stall). Hashed only if set (cached rounds stay valid).
    fallback_tangent: str = field(default="lagged", metadata={"hash_if_set": True})
    qp_solver: str = "ipopt"  # the LTV QPs' solver: "ipopt" or "hpipm" (snocp.qp, stage-structured)
    qp_options: dict = field(default_factory=dict)  # hpipm: {"inf": ..., "hpipm": {mode, iter_max, ...}}
    # Offset-free MPC: a constant disturbance on xdot, filtered from the one-step prediction
    # errors (gain, 0 = off), on these state entries (None = all). Hashed only if set, so the
    # cached aggregation rounds (whose hash covers the structured section) stay valid.
    disturbance_gain: float = field(default=0.0, metadata={"hash_if_set": True})
    disturbance_indices: tuple | None = field(default=None, metadata={"hash_if_set": True})
    # The stage cost on u - u_s, u_s the control that holds the goal under the model plus the
    # disturbance estimate (offset-free MPC's target calculation; snocp.mpc.LTVController.steady_control)
    target_control: bool = field(default=False, metadata={"hash_if_set": True})


@dataclass(frozen=True)
class MPPIConfig:
    num_samples: int = 500
    lambda_: float = 1.0
    noise_sigma: tuple | None = None  # per control; None = a quarter of the control range
    horizon: int | None = None  # None = ocp.horizon
    seed: int = 0
    # pytorch-mppi's other knobs (snocp.mppi.MPPIController; each default is the plain MPPI of
    # before). hash_if_set: a problem that does not set them keeps its run's problem hash.
    terminal_weight: float = field(default=1.0, metadata={"hash_if_set": True})  # x the OCP's terminal cost
    variant: str = field(default="mppi", metadata={"hash_if_set": True})  # mppi | smppi | kmppi
    iterations: int = field(default=1, metadata={"hash_if_set": True})  # MPPI updates per control step
    sample_null_action: bool = field(default=False, metadata={"hash_if_set": True})
    noise_abs_cost: bool = field(default=False, metadata={"hash_if_set": True})
    bound_penalty: float = field(default=1e3, metadata={"hash_if_set": True})  # x the state-bound violation
    w_action_seq_cost: float = field(default=1.0, metadata={"hash_if_set": True})  # smppi only
    delta_t: float = field(default=1.0, metadata={"hash_if_set": True})  # smppi only
    num_support_pts: int | None = field(default=None, metadata={"hash_if_set": True})  # kmppi; None = horizon // 2
    kernel_sigma: float = field(default=1.0, metadata={"hash_if_set": True})  # kmppi only


@dataclass(frozen=True)
class SuccessConfig:
    kind: str = "final_state"
    tolerance: tuple = ()
    hold_time: float = 0.0


@dataclass(frozen=True)
class TaskConfig:
    goal_state: tuple
    goal_indices: tuple = ()
    angle_indices: tuple = ()


@dataclass(frozen=True)
class EvaluationConfig:
    episodes: int
    steps: int
    success: SuccessConfig
    seed: int = 0
    modes: tuple = ("structured", "autodiff")
    start_low: tuple | None = None
    start_high: tuple | None = None
    goal_low: tuple | None = None
    goal_high: tuple | None = None
    max_failed_solves: int = 20


@dataclass(frozen=True)
class Problem:
    """A validated problem: one attribute per section of the problem file (``env``, ``data``,
    ``model``, ``train``, ``ocp``, ``structured``, ``task``, ``evaluation``, ``mppi``), each a frozen
    dataclass with the file's fields and their defaults (docs/pipeline.md). Made by
    :func:`snocp.load_problem` or :func:`snocp.problem`; change a field with
    ``dataclasses.replace``."""

    name: str
    path: str
    env: EnvConfig
    data: DataConfig
    model: ModelConfig
    train: TrainConfig
    ocp: OCPConfig
    structured: StructuredConfig
    task: TaskConfig
    evaluation: EvaluationConfig
    mppi: MPPIConfig = field(default_factory=MPPIConfig)
    base_dir: str = "."  # where relative paths of the problem (env.import, data.source) start
    plant: Any = None  # snocp.plants.PlantSetup once resolved; None without a plant

    @property
    def nx(self) -> int:
        return len(self.task.goal_state)

    @property
    def nu(self) -> int:
        return len(self.ocp.u_lower)

    def section_hash(self, *sections: str, extra: str = "") -> str:
        """A short hash of the named sections (what produced an artifact)."""
        blob = json.dumps({s: _jsonable(getattr(self, s)) for s in sections}, sort_keys=True)
        return hashlib.sha256((blob + extra).encode()).hexdigest()[:12]


def hashed_fields(obj: Any) -> dict:
    """A config dataclass as the dict its cache keys are made of. Fields added later carry the
    metadata ``hash_if_set`` and count only when changed from their default, so the caches of
    problems that do not use them stay valid. Fields with ``own_hash`` (``data.aggregation``) are
    left out: what they make is cached under hashes of its own."""

    return {
        f.name: getattr(obj, f.name)
        for f in dataclasses.fields(obj)
        if not f.metadata.get("own_hash")
        and not (f.metadata.get("hash_if_set") and getattr(obj, f.name) == _field_default(f))
    }


def _field_default(f: dataclasses.Field) -> Any:
    """A dataclass field's default (a fresh value of its default_factory), or ``...`` if it has none."""
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return ...


def default(section: type, name: str) -> Any:
    """The default of field ``name`` of the section dataclass ``section`` (e.g.
    ``default(StructuredConfig, "fallback_hold")``), or ``...`` for a field the file must give:
    the one place each problem-file default is written."""
    fields = {f.name: f for f in dataclasses.fields(section)}
    if name not in fields:
        raise KeyError(f"{section.__name__} has no field {name!r}")
    return _field_default(fields[name])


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


# ----------------------------------------------------------------------------- readers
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
                raise self.error(_key_text(key), f"unknown key{hint}")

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


def _key_text(key: Any) -> str:
    """A key as a field name in a one-line message (repr where it would not print as one line)."""
    text = str(key)
    return text if text.isprintable() and text.strip() == text and text else repr(text)


def _show(v: Any) -> str:
    text = repr(v) if not isinstance(v, (dict, list)) else type(v).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _ipopt_options(r: _Reader, key: str, solver: str = "IPOPT") -> dict | None:
    """A mapping of IPOPT (or fatrop) options: strings or finite numbers (numeric strings become
    numbers). IPOPT's are then checked by IPOPT itself (:func:`_check_ipopt`). Absent or null:
    the field's default."""
    if not r.has(key):
        return r.default(key)
    ipopt = r.get(key)
    if not isinstance(ipopt, dict):
        raise r.error(key, f"expected a mapping of {solver} options, got {_show(ipopt)}")
    out = {}
    for k, v in ipopt.items():
        where = f"{key}.{_key_text(k)}"
        if not isinstance(v, (str, int, float)) or (isinstance(v, bool) and solver != "fatrop"):
            hint = ""
            if isinstance(v, bool) and solver == "IPOPT" and "yes" in _ipopt_settings(_ipopt_doc(str(k))):
                hint = f" (YAML reads {'yes' if v else 'no'} as a boolean: quote it, '{'yes' if v else 'no'}')"
            raise r.error(where, f"expected a string or number, got {_show(v)}{hint}")
        if isinstance(v, str) and _number(v) is not None:
            v = _number(v)
        if isinstance(v, int) and not isinstance(v, bool) and abs(v) > IPOPT_INT_MAX:
            try:
                float(v)
            except OverflowError:  # an integer beyond any float
                raise r.error(where, f"expected a finite number, got an integer of {len(str(abs(v)))} digits") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise r.error(where, f"expected a finite number, got {v}")
        out[str(k)] = v
    if solver == "IPOPT":
        _check_ipopt(r, key, out)
    return out


# ----------------------------------------------------------------------------- IPOPT's own check
# IPOPT's integer options are C ints; CasADi passes a float to one truncated, and a larger
# integer wrapped around.
IPOPT_INT_MAX = 2**31 - 1
# Options naming a file: IPOPT writes (output_file) or reads (option_file_name) it as soon as the
# solver is made, so they are checked as strings only, and the probe reads no options file.
IPOPT_FILE_OPTIONS = ("output_file", "option_file_name")
_IPOPT_PROBE_BASE = {"print_level": 1, "sb": "yes", "option_file_name": ""}
_NOT_A_SETTING = "snocp-not-a-setting"  # a string no enumerated IPOPT option accepts


def _check_ipopt(r: _Reader, key: str, opts: dict) -> None:
    """Have IPOPT take ``opts``: a one-variable NLP made and solved with them once (cached per
    option set); where IPOPT refuses, each option alone finds the one at fault and IPOPT's own
    explanation (the valid settings, the range) becomes the message."""
    probe = {}
    for k, v in opts.items():
        where = f"{key}.{_key_text(k)}"
        if k in IPOPT_FILE_OPTIONS:
            if not isinstance(v, str):
                raise r.error(where, f"expected a file name (a string), got {_show(v)}")
            continue
        if isinstance(v, (int, float)) and not (isinstance(v, int) and abs(v) <= IPOPT_INT_MAX):
            # a fraction, or a number beyond a C int: fine for a real option only
            kind = _ipopt_kind(k)
            if kind == "integer":
                if isinstance(v, float) and not v.is_integer():
                    raise r.error(where, f"expected an integer, got {v!r}")
                if abs(v) > IPOPT_INT_MAX:
                    raise r.error(
                        where,
                        f"expected an integer of at most {IPOPT_INT_MAX} (IPOPT's integers are 32-bit), got {v:.6g}",
                    )
            elif isinstance(v, int) and abs(v) >= 2**63:
                v = opts[k] = float(v)  # beyond CasADi's 64-bit integers
        probe[k] = v
    if not probe or _ipopt_rejects(_frozen(probe)) is None or _ipopt_rejects(()) is not None:
        return  # taken; or no IPOPT to ask (a CasADi without it: the solve says so)
    for k, v in probe.items():
        text = _ipopt_rejects(_frozen({k: v}))
        if text is not None:
            raise r.error(f"{key}.{_key_text(k)}", _ipopt_reason(k, v, text))
    text = _ipopt_rejects(_frozen(probe))
    raise r.error(key, f"rejected by IPOPT (the options together): {_ipopt_gist(text)}")


def _frozen(opts: dict) -> tuple:
    """An option set as a cache key (1 and 1.0 kept apart: IPOPT types them)."""
    return tuple((k, type(v).__name__, v) for k, v in opts.items())


@functools.lru_cache(maxsize=1024)
def _ipopt_rejects(frozen: tuple) -> str | None:
    """None if IPOPT takes these options (the NLP is made and solved), else what IPOPT and CasADi
    said: the exception's message and IPOPT's output."""
    import contextlib
    import io

    import casadi as ca

    opts = {**_IPOPT_PROBE_BASE, **{k: v for k, _, v in frozen if k not in IPOPT_FILE_OPTIONS}}
    x = ca.MX.sym("x")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            solver = ca.nlpsol(
                "snocp_ipopt_probe",
                "ipopt",
                {"x": x, "f": (x - 1) ** 2, "g": x},
                {"ipopt": opts, "print_time": False, "error_on_fail": False},
            )
            solver(x0=0, lbg=-10, ubg=10)
    except Exception as exc:  # noqa: BLE001 (CasADi's RuntimeError; a value it cannot convert)
        return f"{type(exc).__name__}: {exc}\n{out.getvalue()}"
    status = solver.stats().get("return_status", "")
    return f"{status}\n{out.getvalue()}" if status == "Invalid_Option" else None


@functools.cache
def _ipopt_kind(name: str) -> str | None:
    """ "integer", "real" or "string": the type IPOPT gives option ``name`` (None if unknown),
    from CasADi's complaint when it is given a value of another type."""
    text = _ipopt_doc(name)
    if '"is_int()"' in text:
        return "integer"
    if '"is_double()"' in text:
        return "real"
    if "No such IPOPT option" in text:
        return None
    return "string"


def _ipopt_doc(name: str) -> str:
    """What IPOPT says of option ``name`` given a string it takes for no option: its valid
    settings, or (from CasADi) the type it expects, or that there is no such option. Nothing for
    an option naming a file (any string is one)."""
    return "" if name in IPOPT_FILE_OPTIONS else _ipopt_rejects(_frozen({name: _NOT_A_SETTING})) or ""


def _ipopt_reason(name: str, value: Any, text: str) -> str:
    """What IPOPT's refusal of ``name: value`` means, in one line."""
    if "No such IPOPT option" in text:
        close = difflib.get_close_matches(name, _ipopt_option_names(), n=1)
        return "not an IPOPT option" + (f" (did you mean '{close[0]}'?)" if close else "")
    if '"is_int()"' in text:
        return f"expected an integer, got {_show(value)}"
    if '"is_double()"' in text:
        return f"expected a number, got {_show(value)}"
    if '"is_string()"' in text:
        settings = _ipopt_settings(_ipopt_doc(name))
        return (
            f"expected one of {', '.join(settings)}, got {_show(value)}"
            if settings
            else f"expected a string, got {_show(value)}"
        )
    if "is not a valid setting" in text:
        settings = _ipopt_settings(text)
        if settings:
            return f"expected one of {', '.join(settings)}, got {_show(value)}"
        expected = _ipopt_range(text)
        if expected:
            return f"expected {expected}, got {_show(value)}"
    return f"rejected by IPOPT: {_ipopt_gist(text)}"


def _ipopt_settings(text: str) -> list[str]:
    """The valid settings IPOPT lists after refusing a string option's value."""
    lines = text.splitlines()
    if "Valid Settings:" not in lines:
        return []
    out = []
    for line in lines[lines.index("Valid Settings:") + 1 :]:
        if not line.startswith("\t"):
            break
        out.append(line.split()[0] if line.split() else "")
    return [s for s in out if s and s != "*"]


def _ipopt_range(text: str) -> str | None:
    """'an integer >= 0', 'a number > 0 and <= 0.5': the range IPOPT prints for a numeric option."""
    import re

    kind = re.search(r"^### \S+ \((Integer|Real Number)\)", text, re.M)
    bounds = re.search(r"^(\S+) (<=?) \(.*\) (<=?) (\S+)$", text, re.M)
    if not kind or not bounds:
        return None
    lo, lo_op, hi_op, hi = bounds.groups()
    parts = ([f"{'>' if lo_op == '<' else '>='} {lo}"] if lo != "-inf" else []) + (
        [f"{hi_op} {hi}"] if hi != "+inf" else []
    )
    what = "an integer" if kind.group(1) == "Integer" else "a number"
    return " ".join([what, " and ".join(parts)]) if parts else what


def _ipopt_gist(text: str | None) -> str:
    """One line of what IPOPT or CasADi said (the library error of a linear solver, ...)."""
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    for ln in lines:
        if ln.startswith("Exception message:"):
            return ln[len("Exception message:") :].strip()[:160]
    for ln in lines:
        if ln.startswith("Setting:"):
            return ln[:160]
    if lines and lines[0] == "Invalid_Option":
        return "its solve ends with Invalid_Option"
    return (lines[-1] if lines else "no explanation")[:160]


@functools.cache
def _ipopt_option_names() -> tuple[str, ...]:
    """Every option IPOPT registers, from its own documentation (for a did-you-mean)."""
    import contextlib
    import io
    import re

    import casadi as ca

    x = ca.MX.sym("x")
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            ca.nlpsol(
                "snocp_ipopt_doc",
                "ipopt",
                {"x": x, "f": x**2},
                {
                    "ipopt": {
                        "print_level": 5,
                        "sb": "yes",
                        "option_file_name": "",
                        "print_options_documentation": "yes",
                        "print_advanced_options": "yes",
                    },
                    "print_time": False,
                },
            )
    except Exception:  # noqa: BLE001 (no list, no hint)
        return ()
    return tuple(dict.fromkeys(re.findall(r"^([A-Za-z][A-Za-z0-9_]*) {2,}\S", out.getvalue(), re.M)))


def _fatrop_options(r: _Reader, key: str) -> dict:
    """fatrop's options, checked by fatrop itself on a one-stage problem (CasADi passes them on
    unchecked, and fatrop rejects an unknown one only when it solves)."""
    opts = _ipopt_options(r, key, "fatrop")
    for k, v in opts.items():
        problem = _fatrop_rejects(k, v)
        if problem:
            raise r.error(f"{key}.{k}", problem)
    return opts


@functools.cache
def _fatrop_rejects(name: str, value: Any) -> str | None:
    import casadi as ca

    x, u = ca.MX.sym("x"), ca.MX.sym("u")
    x1 = ca.MX.sym("x1")
    nlp = {"x": ca.vertcat(x, u, x1), "f": x1**2 + u**2, "g": ca.vertcat(x1 - x - u, x - 1)}
    try:
        solver = ca.nlpsol(
            "probe",
            "fatrop",
            nlp,
            {
                "structure_detection": "auto",
                "equality": [True, True],
                "print_time": False,
                "error_on_fail": False,
                "fatrop": {"print_level": 0, name: value},
            },
        )
        solver(x0=0, lbg=0, ubg=0)
    except RuntimeError as exc:
        text = str(exc).strip().splitlines()[-1]
        return "not a fatrop option" if "not supported" in text else f"rejected by fatrop: {text[-120:]}"
    return None


def _qp_options(r: _Reader, key: str) -> dict:
    """HPIPM's options as CasADi's conic takes them: ``inf`` (the number that stands for an
    infinite bound) and ``hpipm`` (a mapping of HPIPM's own settings)."""
    if not r.has(key):
        return r.default(key)
    opts = r.section(key, ("inf", "hpipm"))
    out = {}
    if opts.has("inf"):
        out["inf"] = opts.float("inf", positive=True)
    if opts.has("hpipm"):
        h = opts.section("hpipm", HPIPM_OPTIONS)
        out["hpipm"] = {}
        for k in h.data:
            out["hpipm"][k] = (
                h.str(k, choices=HPIPM_MODES)
                if k == "mode"
                else h.float(k, minimum=0.0)
                if k
                in (
                    "mu0",
                    "alpha_min",
                    "res_g_max",
                    "res_b_max",
                    "res_d_max",
                    "res_m_max",
                    "reg_prim",
                    "lam_min",
                    "t_min",
                )
                else h.int(k, minimum=0)
            )
    return out


def _terminal_weight(o, nx: int) -> tuple | str:
    """ocp.Q_terminal: a diagonal, or ``lqr`` (the LQR cost-to-go of the model at the goal)."""
    v = o.get("Q_terminal")
    if isinstance(v, str):
        if v != LQR_TERMINAL:
            raise o.error("Q_terminal", f"expected a list of {nx} numbers >= 0 or '{LQR_TERMINAL}', got {_show(v)}")
        return v
    return o.vector("Q_terminal", nx, minimum=0.0)


def _check_bounds(r: _Reader, lo_key: str, hi_key: str, lo: tuple, hi: tuple) -> None:
    for i, (a, b) in enumerate(zip(lo, hi)):
        if a > b:
            raise r.error(hi_key, f"entry {i}: expected {lo_key} <= {hi_key}, got {a} > {b}")


# ----------------------------------------------------------------------------- loading
def read_yaml(path: str | os.PathLike) -> tuple[str, dict]:
    """Read a problem file into a mapping; every failure is a one-line ConfigError."""
    shown = str(path)
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{shown}: no such file")
    if p.is_dir():
        raise ConfigError(f"{shown}: is a directory, expected a YAML problem file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{shown}: cannot read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{shown}: not a text file (invalid UTF-8), expected YAML") from None
    if "\x00" in text:
        raise ConfigError(f"{shown}: not a text file (binary data), expected YAML")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{shown}: invalid YAML{where}: {problem}") from None
    if doc is None:
        raise ConfigError(f"{shown}: file is empty, expected a mapping of problem sections")
    if not isinstance(doc, dict):
        raise ConfigError(f"{shown}: expected a mapping of problem sections, got {type(doc).__name__}")
    return shown, doc


def load_problem(path: str | os.PathLike, resolve: bool = True) -> Problem:
    """Load and validate a problem file; with ``resolve``, also make its plant once (the env id,
    kwargs, time step and dimensions are checked before any work)."""
    shown, doc = read_yaml(path)
    return problem_from_dict(doc, shown, Path(path).resolve().parent, Path(path).stem, resolve=resolve)


def problem_from_dict(
    doc: dict,
    shown: str = "<problem>",
    base_dir: str | os.PathLike = ".",
    default_name: str = "problem",
    resolve: bool = True,
) -> Problem:
    """The problem of a mapping with the problem file's sections: the same schema, checks and
    messages as a YAML file (``shown`` names the source in errors). In Python, ``ocp.stage_cost``,
    ``ocp.terminal_cost`` and ``env.entry_point`` may also be the objects themselves."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{shown}: expected a mapping of problem sections, got {type(doc).__name__}")
    top = _Reader(
        shown, "", doc, ("name", "env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")
    )
    name = top.str("name", default_name)

    has_source = isinstance(doc.get("data"), dict) and doc["data"].get("source") is not None
    e = top.section(
        "env",
        ("id", "dt", "kwargs", "import", "entry_point", "state_labels", "control_labels"),
        required=not has_source,
        schema=EnvConfig,
    )
    env_id = e.str("id") if (e.has("id") or not has_source) else None
    kwargs = e.get("kwargs") or e.default("kwargs")  # null (or empty): none
    if not isinstance(kwargs, dict):
        raise e.error("kwargs", f"expected a mapping, got {_show(kwargs)}")
    imports = e.get("import")
    imports = [imports] if isinstance(imports, str) else imports
    if not isinstance(imports, list) or not all(isinstance(m, str) and m for m in imports):
        raise e.error("import", f"expected a module name or .py path, or a list of them, got {_show(imports)}")
    entry_point = e.get("entry_point")
    if (
        entry_point is not None
        and not callable(entry_point)
        and (not isinstance(entry_point, str) or ":" not in entry_point)
    ):
        raise e.error("entry_point", f"expected 'module:Class' (or 'file.py:Class'), got {_show(entry_point)}")
    labels = {}
    for key in ("state_labels", "control_labels"):
        v = e.get(key)
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise e.error(key, f"expected a list of strings, got {_show(v)}")
        labels[key] = tuple(v)
    env = EnvConfig(
        id=env_id,
        dt=e.float("dt", positive=True) if e.has("dt") else None,
        kwargs=dict(kwargs),
        imports=tuple(imports),
        entry_point=entry_point,
        **labels,
    )

    t = top.section("task", ("goal_state", "goal_indices", "angle_indices"), schema=TaskConfig)
    goal_state = t.vector("goal_state")
    nx = len(goal_state)
    # A goal of the wrong length would otherwise be reported at the first state vector read.
    ocp_raw = doc.get("ocp") if isinstance(doc.get("ocp"), dict) else {}
    state_keys = [k for k in ("Q", "Q_terminal", "x_lower", "x_upper") if isinstance(ocp_raw.get(k), list)]
    lengths = {len(ocp_raw[k]) for k in state_keys}
    if len(state_keys) >= 2 and len(lengths) == 1 and nx not in lengths:
        raise t.error(
            "goal_state", f"expected {lengths.pop()} entries (as {', '.join('ocp.' + k for k in state_keys)}), got {nx}"
        )
    task = TaskConfig(
        goal_state=goal_state, goal_indices=t.indices("goal_indices", nx), angle_indices=t.indices("angle_indices", nx)
    )

    o = top.section(
        "ocp",
        (
            "horizon",
            "Q",
            "R",
            "Q_terminal",
            "x_lower",
            "x_upper",
            "u_lower",
            "u_upper",
            "ipopt",
            "soft_bound_weight",
            "fd_ipopt",
            "fd_method",
            "wrap_angles",
            "stage_cost",
            "terminal_cost",
            "solver",
            "fatrop",
            "plan",
        ),
        schema=OCPConfig,
    )
    u_lower = o.vector("u_lower")
    nu = len(u_lower)
    u_upper = o.vector("u_upper", nu)
    _check_bounds(o, "u_lower", "u_upper", u_lower, u_upper)
    x_lower = o.vector("x_lower", nx, allow_inf=True, null_entry=-math.inf)
    x_upper = o.vector("x_upper", nx, allow_inf=True, null_entry=math.inf)
    _check_bounds(o, "x_lower", "x_upper", x_lower, x_upper)
    ocp = OCPConfig(
        horizon=o.int("horizon", minimum=1),
        Q=o.vector("Q", nx, minimum=0.0),
        R=o.vector("R", nu, minimum=0.0),
        Q_terminal=_terminal_weight(o, nx),
        x_lower=x_lower,
        x_upper=x_upper,
        u_lower=u_lower,
        u_upper=u_upper,
        ipopt=_ipopt_options(o, "ipopt"),
        soft_bound_weight=o.float("soft_bound_weight", minimum=0.0),
        fd_ipopt={**o.default("fd_ipopt"), **_ipopt_options(o, "fd_ipopt")},  # merged over the default
        fd_method=o.str("fd_method", choices=FD_METHODS),
        wrap_angles=o.bool("wrap_angles"),
        stage_cost=_function_ref(o, "stage_cost"),
        terminal_cost=_function_ref(o, "terminal_cost"),
        solver=o.str("solver", choices=NLP_SOLVERS),
        fatrop=_fatrop_options(o, "fatrop"),
        plan=_plan(o, nx, nu),
    )
    if ocp.wrap_angles and not task.angle_indices:
        raise o.error("wrap_angles", "task.angle_indices is empty: no angle to wrap")
    if ocp.Q_terminal == LQR_TERMINAL:
        if ocp.stage_cost is not None:
            raise o.error("Q_terminal", f"{LQR_TERMINAL} needs the built-in cost (Q, R): ocp.stage_cost is set")
        if min(ocp.R) <= 0:
            raise o.error("Q_terminal", f"{LQR_TERMINAL} needs every entry of ocp.R > 0, got {min(ocp.R)}")

    d = top.section(
        "data",
        (
            "trajectories",
            "max_steps",
            "seed",
            "start_low",
            "start_high",
            "hold_steps",
            "source",
            "state_columns",
            "control_columns",
            "aggregation",
            "control_scales",
            "probes",
        ),
        required=False,
        schema=DataConfig,
    )
    source = d.str("source")
    columns = {}
    for key, n in (("state_columns", nx), ("control_columns", nu)):
        v = d.get(key)
        if v is not None:
            if source is None or not source.endswith(".csv"):
                raise d.error(key, "names columns of a CSV data.source")
            if not isinstance(v, list) or not all(isinstance(c, str) and c for c in v) or len(v) != n:
                raise d.error(key, f"expected a list of {n} column names, got {_show(v)}")
            v = tuple(v)
        columns[key] = v
    if source is not None:
        for key in ("trajectories", "max_steps", "start_low", "start_high", "hold_steps", "control_scales", "probes"):
            if d.has(key):
                raise d.error(key, "data.source is set: the data come from that file, not from collection")
        if not (Path(base_dir) / source).is_file():
            raise d.error("source", f"no such file {source!r} (relative to {base_dir})")
    data = DataConfig(
        trajectories=d.int("trajectories", minimum=1),
        max_steps=d.int("max_steps", minimum=1),
        seed=d.int("seed", minimum=0),
        hold_steps=d.int("hold_steps", minimum=1),
        start_low=d.vector("start_low", nx),
        start_high=d.vector("start_high", nx),
        source=source,
        control_scales=_control_scales(d),
        probes=_probes(d, env, nx),
        aggregation=_aggregation(d, env),
        **columns,
    )
    if (data.start_low is None) != (data.start_high is None):
        raise d.error("start_high", "start_low and start_high must be given together")
    if data.start_low is not None:
        _check_bounds(d, "start_low", "start_high", data.start_low, data.start_high)

    m = top.section(
        "model",
        (
            "hidden",
            "activation",
            "state_offset",
            "control_affine",
            "wrap_offset",
            "ensemble",
            "normalize",
            "zero_A_columns",
        ),
        required=False,
        schema=ModelConfig,
    )
    control_affine = m.bool("control_affine")
    hidden = m.get("hidden")
    if (
        not isinstance(hidden, list)
        or not hidden
        or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden)
    ):
        raise m.error("hidden", f"expected a non-empty list of positive layer widths, got {_show(hidden)}")
    if "state_offset" in m.data:  # a vector, or null for the paper's x_o = 0
        state_offset = m.vector("state_offset", nx)
    else:  # absent: at the task's goal state, where A is then exact
        state_offset = task.goal_state if any(v != 0 for v in task.goal_state) else None
    wrap_offset = m.bool("wrap_offset", ocp.wrap_angles)  # absent: as the cost wraps its angles
    if wrap_offset and not task.angle_indices:
        raise m.error("wrap_offset", "task.angle_indices is empty: no angle to wrap")
    model = ModelConfig(
        hidden=tuple(hidden),
        activation=m.str("activation", choices=ACTIVATIONS),
        state_offset=state_offset,
        control_affine=control_affine,
        wrap_indices=tuple(task.angle_indices) if wrap_offset else (),
        ensemble=m.int("ensemble", minimum=1),
        normalize=m.bool("normalize"),
        zero_A_columns=m.indices("zero_A_columns", nx),
    )
    if model.zero_A_columns and not model.normalize:
        raise m.error("zero_A_columns", "needs model.normalize: true (the zero columns are set in its scaling)")

    tr = top.section(
        "train",
        (
            "epochs",
            "batch_size",
            "lr",
            "val_fraction",
            "seed",
            "threads",
            "normalize_loss",
            "jacobian_weight",
            "rollout_steps",
            "rollout_weight",
            "precision",
            "members",
            "processes",
            "lr_final",
            "weight_decay",
            "control_loss_weight",
            "control_loss_rows",
        ),
        required=False,
        schema=TrainConfig,
    )
    train = TrainConfig(
        epochs=tr.int("epochs", minimum=1),
        batch_size=tr.int("batch_size", minimum=1),
        lr=tr.float("lr", positive=True),
        val_fraction=tr.float("val_fraction", positive=True, maximum=0.95),
        seed=tr.int("seed", minimum=0),
        threads=tr.int("threads", minimum=1),
        normalize_loss=tr.bool("normalize_loss"),
        jacobian_weight=tr.float("jacobian_weight", minimum=0.0),
        rollout_steps=tr.int("rollout_steps", minimum=1),
        rollout_weight=tr.float("rollout_weight", minimum=0.0),
        precision=tr.str("precision", choices=PRECISIONS),
        members=tr.int("members", minimum=1),
        processes=tr.int("processes", minimum=1),
        lr_final=tr.float("lr_final", positive=True),
        weight_decay=tr.float("weight_decay", minimum=0.0),
        control_loss_weight=tr.float("control_loss_weight", minimum=0.0),
        control_loss_rows=tr.indices("control_loss_rows", nx),
    )
    if train.control_loss_weight > 0 and (train.control_loss_rows is None or len(train.control_loss_rows) != nu):
        raise tr.error(
            "control_loss_rows",
            f"expected {nu} state indices (one xdot row per control) with "
            f"control_loss_weight > 0, got "
            f"{_show(tr.get('control_loss_rows')) if tr.has('control_loss_rows') else 'none'}",
        )
    if train.lr_final is not None and train.lr_final > train.lr:
        raise tr.error(
            "lr_final", f"expected a number <= train.lr ({train.lr:g}): the rate decays, got {train.lr_final:g}"
        )

    s = top.section(
        "structured",
        (
            "method",
            "sqp_iterations",
            "proximal_weight",
            "step_tolerance",
            "first_iterations",
            "line_search",
            "ipopt",
            "exact_fallback",
            "stall_ratio",
            "fallback_hold",
            "fallback_hold_max",
            "fallback_tangent",
            "qp_solver",
            "qp_options",
            "disturbance_gain",
            "disturbance_indices",
            "target_control",
        ),
        required=False,
        schema=StructuredConfig,
    )
    structured = StructuredConfig(
        method=s.str("method", choices=STRUCTURED_METHODS),
        sqp_iterations=s.int("sqp_iterations", minimum=1),
        proximal_weight=s.float("proximal_weight", minimum=0.0),
        step_tolerance=s.float("step_tolerance", positive=True),
        first_iterations=s.int("first_iterations", minimum=1),
        line_search=s.bool("line_search"),
        ipopt=_ipopt_options(s, "ipopt"),
        exact_fallback=s.bool("exact_fallback"),
        stall_ratio=s.float("stall_ratio", positive=True),
        fallback_hold=s.int("fallback_hold", minimum=0),
        fallback_hold_max=s.int("fallback_hold_max", minimum=0),
        fallback_tangent=s.str("fallback_tangent", choices=FALLBACK_TANGENTS),
        qp_solver=s.str("qp_solver", choices=QP_SOLVERS),
        qp_options=_qp_options(s, "qp_options"),
        disturbance_gain=s.float("disturbance_gain", minimum=0.0, maximum=1.0),
        disturbance_indices=s.indices("disturbance_indices", nx),
        target_control=s.bool("target_control"),
    )

    plantless = env.id is None  # a model from a log, driven by the user's own loop: no episodes here
    ev = top.section(
        "evaluation",
        (
            "episodes",
            "steps",
            "seed",
            "modes",
            "success",
            "start_low",
            "start_high",
            "goal_low",
            "goal_high",
            "max_failed_solves",
        ),
        required=not plantless,
        schema=EvaluationConfig,
    )
    modes = ev.get("modes")
    if not isinstance(modes, list) or not modes:
        raise ev.error("modes", f"expected a non-empty list of modes, got {_show(modes)}")
    for mode in modes:
        if mode not in MODES:
            close = difflib.get_close_matches(str(mode), MODES, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ev.error("modes", f"expected modes from {', '.join(MODES)}, got {_show(mode)}{hint}")
    if len(set(modes)) != len(modes):
        raise ev.error("modes", "modes must not repeat")
    sc = ev.section("success", ("kind", "tolerance", "hold_time"), required=not plantless, schema=SuccessConfig)
    kind = sc.str("kind", sc.default("kind") if plantless else ..., choices=SUCCESS_KINDS)
    tol = (
        ()
        if kind == "terminated"
        else sc.vector(
            "tolerance", nx, [None] * nx if plantless else ..., minimum=0.0, allow_inf=True, null_entry=math.inf
        )
    )
    success = SuccessConfig(kind=kind, tolerance=tol, hold_time=sc.float("hold_time", minimum=0.0))
    ng = len(task.goal_indices)
    evaluation = EvaluationConfig(
        episodes=ev.int("episodes", 1 if plantless else ..., minimum=1),
        steps=ev.int("steps", 1 if plantless else ..., minimum=1),
        seed=ev.int("seed", minimum=0),
        modes=tuple(modes),
        success=success,
        start_low=ev.vector("start_low", nx),
        start_high=ev.vector("start_high", nx),
        goal_low=ev.vector("goal_low", ng) if ng else None,
        goal_high=ev.vector("goal_high", ng) if ng else None,
        max_failed_solves=ev.int("max_failed_solves", minimum=1),
    )
    if (evaluation.start_low is None) != (evaluation.start_high is None):
        raise ev.error("start_high", "start_low and start_high must be given together")
    if evaluation.start_low is not None:
        _check_bounds(ev, "start_low", "start_high", evaluation.start_low, evaluation.start_high)
    if (evaluation.goal_low is None) != (evaluation.goal_high is None):
        raise ev.error("goal_high", "goal_low and goal_high must be given together")
    if evaluation.goal_low is not None:
        _check_bounds(ev, "goal_low", "goal_high", evaluation.goal_low, evaluation.goal_high)
    for key in ("goal_low", "goal_high"):
        if not ng and ev.has(key):
            raise ev.error(key, "task.goal_indices is empty, so the goal is fixed")
    _check_aggregation(d, data.aggregation, evaluation)

    mppi = _mppi(top, nu, ocp.horizon)

    problem = Problem(
        name=name,
        path=shown,
        env=env,
        data=data,
        model=model,
        train=train,
        ocp=ocp,
        structured=structured,
        task=task,
        evaluation=evaluation,
        mppi=mppi,
        base_dir=str(base_dir),
    )
    _check_cost(problem)
    return resolve_plant(problem) if resolve else problem


def _check_cost(problem: Problem) -> None:
    """Build the cost once, so that a user cost that cannot be imported or called fails here."""
    from snocp.cost import from_config

    o = problem.ocp
    if o.stage_cost is None and o.terminal_cost is None:
        return
    field_name = "ocp.terminal_cost" if o.stage_cost is None else "ocp.stage_cost"
    try:
        from_config(o, problem.task, problem.nx, problem.nu, problem.base_dir)
    except Exception as exc:  # noqa: BLE001 (the user's code: any failure, reported in one line)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if msg.startswith("ocp."):
            raise ConfigError(f"{problem.path}: {msg}") from None
        ref = o.stage_cost if o.stage_cost is not None else o.terminal_cost
        shown = ref if isinstance(ref, str) else getattr(ref, "__name__", repr(ref))
        raise ConfigError(f"{problem.path}: {field_name}: cannot load {shown!r}: {type(exc).__name__}: {msg}") from None


def _mppi(top: _Reader, nu: int, ocp_horizon: int) -> MPPIConfig:
    """The ``mppi`` section (absent: the defaults). The variant's own knobs are refused for another
    variant (they would do nothing); KMPPI's control points fit in its horizon, and its kernel
    width leaves their kernel matrix invertible."""
    mp = top.section(
        "mppi",
        (
            "num_samples",
            "lambda",
            "noise_sigma",
            "horizon",
            "seed",
            "terminal_weight",
            "variant",
            "iterations",
            "sample_null_action",
            "noise_abs_cost",
            "bound_penalty",
            "w_action_seq_cost",
            "delta_t",
            "num_support_pts",
            "kernel_sigma",
        ),
        required=False,
        schema=MPPIConfig,
    )
    mppi = MPPIConfig(
        num_samples=mp.int("num_samples", minimum=1),
        lambda_=mp.float("lambda", positive=True),
        noise_sigma=mp.vector("noise_sigma", nu, minimum=0.0),
        horizon=mp.int("horizon", minimum=1),
        seed=mp.int("seed", minimum=0),
        terminal_weight=mp.float("terminal_weight", minimum=0.0),
        variant=mp.str("variant", choices=MPPI_VARIANTS),
        iterations=mp.int("iterations", minimum=1),
        sample_null_action=mp.bool("sample_null_action"),
        noise_abs_cost=mp.bool("noise_abs_cost"),
        bound_penalty=mp.float("bound_penalty", minimum=0.0),
        w_action_seq_cost=mp.float("w_action_seq_cost", minimum=0.0),
        delta_t=mp.float("delta_t", positive=True),
        num_support_pts=mp.int("num_support_pts", minimum=1),
        kernel_sigma=mp.float("kernel_sigma", positive=True),
    )
    for variant, keys in MPPI_VARIANT_KEYS.items():
        for key in keys:
            if mp.has(key) and mppi.variant != variant:
                raise mp.error(key, f"a setting of variant {variant} only (mppi.variant is {mppi.variant})")
    horizon = mppi.horizon or ocp_horizon
    if mppi.num_support_pts is not None and mppi.num_support_pts > horizon:
        raise mp.error(
            "num_support_pts",
            f"expected at most the MPPI horizon's {horizon} steps "
            f"(mppi.horizon or ocp.horizon), got {mppi.num_support_pts}",
        )
    if mppi.variant == "kmppi":
        n = kmppi_support_pts(mppi.num_support_pts, horizon)
        cond = _kernel_condition(horizon, n, mppi.kernel_sigma)
        if not cond <= MAX_KERNEL_CONDITION:
            points = f"{n} control points ({_spacing(horizon, n):.3g} steps apart)" if n > 1 else "1 control point"
            raise mp.error(
                "kernel_sigma",
                f"at width {mppi.kernel_sigma:g} steps the RBF kernel of the {points} is "
                f"numerically singular (condition number {cond:.2g}); expected a width "
                f"of about the points' spacing",
            )
    return mppi


def kmppi_support_pts(num_support_pts: int | None, horizon: int) -> int:
    """KMPPI's control points: ``mppi.num_support_pts``, or by default half the horizon's steps
    (pytorch-mppi's horizon // 2, at least 1 for a 1-step horizon)."""
    return int(num_support_pts) if num_support_pts else max(1, horizon // 2)


def _spacing(horizon: int, n: int) -> float:
    """Steps between KMPPI's n support points, spread over the horizon's steps 0..T-1."""
    try:
        return (horizon - 1) / (n - 1) if n > 1 else 0.0
    except OverflowError:  # a horizon of more steps than a float holds
        return math.inf


MAX_KERNEL_CONDITION = 1e13  # KMPPI solves with its support points' kernel matrix: ~1e-3 relative error here


def _kernel_condition(horizon: int, n: int, width: float) -> float:
    """The condition number of KMPPI's kernel matrix over its ``n`` support points (pytorch-mppi's
    RBFKernel: exp(-d^2 / (1e-8 + 2 width^2)), points evenly over the horizon's steps 0..T-1). A
    width much wider than the spacing makes every entry 1: singular, and pytorch-mppi fails to build.
    Past 200 points, 200 at the same spacing (the condition number levels off as n grows)."""
    import numpy as np

    try:
        scale = 1e-8 + 2 * width**2  # as pytorch-mppi computes it (a Python float: may overflow)
    except OverflowError:
        return math.inf
    spacing = _spacing(horizon, n)
    if n == 1 or math.isinf(spacing):  # one point, or points too far apart to see each other: [[1]], I
        return 1.0
    tk = spacing * np.arange(min(n, 200), dtype=float)
    with np.errstate(all="ignore"):
        return float(np.linalg.cond(np.exp(-((tk[:, None] - tk[None, :]) ** 2) / scale)))


def _control_scales(d: _Reader) -> tuple | None:
    """``data.control_scales``: amplitudes in (0, 1] of the random controls (absent or null: None)."""
    v = d.vector("control_scales")
    if v is not None and not all(0.0 < a <= 1.0 for a in v):
        raise d.error("control_scales", f"expected numbers in (0, 1] (fractions of the control box), got {list(v)}")
    return v


def _aggregation(d: _Reader, env: EnvConfig) -> AggregationConfig | None:
    """``data.aggregation`` (absent or null: no aggregation); it runs the plant, so it needs env.id."""
    if not d.has("aggregation"):
        return None
    a = d.section(
        "aggregation",
        (
            "rounds",
            "episodes",
            "steps",
            "noise",
            "quiet_steps",
            "epochs",
            "seed",
            "lr",
            "rollout_steps",
            "select",
            "repeat",
        ),
        schema=AggregationConfig,
    )
    if env.id is None:
        raise d.error("aggregation", "runs the closed loop on the plant, and the problem names none (env.id)")
    return AggregationConfig(
        rounds=a.int("rounds", minimum=1),
        episodes=a.int("episodes", minimum=1),
        steps=a.int("steps", minimum=1),
        noise=a.float("noise", minimum=0.0),
        quiet_steps=a.int("quiet_steps", minimum=0),
        epochs=a.int("epochs", minimum=1),
        seed=a.int("seed", minimum=0),
        lr=a.float("lr", positive=True),
        rollout_steps=a.int("rollout_steps", minimum=1),
        select=a.str("select", choices=SELECT),
        repeat=a.int("repeat", minimum=1),
    )


def _probes(d: _Reader, env: EnvConfig, nx: int) -> ProbeConfig | None:
    """``data.probes`` (absent or null: none); it sets the plant's state, so it needs env.id."""
    if d.get("probes") is None:
        return None
    p = d.section("probes", ("samples", "state_low", "state_high", "seed", "control_scale"), schema=ProbeConfig)
    if env.id is None:
        raise d.error("probes", "sets the plant's state, and the problem names no plant (env.id)")
    for key in ("state_low", "state_high"):
        if not p.has(key):
            raise p.error(key, f"expected a list of {nx} numbers (the box the probes' states are drawn from)")
    probes = ProbeConfig(
        samples=p.int("samples", minimum=1),
        state_low=p.vector("state_low", nx),
        state_high=p.vector("state_high", nx),
        seed=p.int("seed", minimum=0),
        control_scale=p.float("control_scale", minimum=0.0, maximum=1.0),
    )
    _check_bounds(p, "state_low", "state_high", probes.state_low, probes.state_high)
    return probes


def _plan(o: _Reader, nx: int, nu: int) -> PlanConfig | None:
    """``ocp.plan`` (absent or null: none); its own weights only for the built-in cost."""
    if o.get("plan") is None:
        return None
    p = o.section(
        "plan", ("steps", "iterations", "replan_every", "Q", "R", "Q_terminal", "track_controls"), schema=PlanConfig
    )
    weights = {}
    for key, n in (("Q", nx), ("R", nu), ("Q_terminal", nx)):
        if p.has(key):
            if o.get("stage_cost") is not None:
                raise p.error(key, "the plan's own weights need the built-in cost (Q, R): ocp.stage_cost is set")
            weights[key] = p.vector(key, n, minimum=0.0)
    return PlanConfig(
        steps=p.int("steps", minimum=1),
        iterations=p.int("iterations", minimum=1),
        replan_every=p.int("replan_every", minimum=1),
        track_controls=p.bool("track_controls"),
        **weights,
    )


def _check_aggregation(d: _Reader, agg: AggregationConfig | None, evaluation: EvaluationConfig) -> None:
    """The rounds' seeds (seed + 1 .. seed + rounds, and seed + rounds + 1 for the last model's
    measurement with ``select: best``) must not include evaluation.seed: the evaluation episodes
    stay disjoint from every episode used for data or for choosing the model. The quiet steps
    are a part of an episode."""
    if agg is None:
        return
    steps = agg.steps or evaluation.steps
    if agg.quiet_steps > steps:
        raise d.error(
            "aggregation.quiet_steps",
            f"expected at most the round episodes' {steps} steps "
            f"(data.aggregation.steps or evaluation.steps), got {agg.quiet_steps}",
        )
    last = agg.seed + agg.rounds + (agg.select == "best")
    if agg.seed < evaluation.seed <= last:
        raise d.error(
            "aggregation.seed",
            f"expected the rounds' seeds {agg.seed + 1}..{last} (seed + 1 .. seed + rounds"
            f"{' + 1' if agg.select == 'best' else ''}) disjoint from evaluation.seed, "
            f"got {agg.seed} (evaluation.seed {evaluation.seed})",
        )


def _function_ref(r: _Reader, key: str) -> Any:
    """A cost function: 'module:function' / 'file.py:function' (checked when the cost is built), or
    in Python the function itself."""
    v = r.get(key)
    if v is None or callable(v):
        return v
    if not isinstance(v, str) or v.count(":") < 1 or not v.rpartition(":")[2]:
        raise r.error(key, f"expected 'module:function' (or 'file.py:function'), got {_show(v)}")
    return v


def resolve_plant(problem: Problem) -> Problem:
    """Make the problem's plant once and check it against the problem (snocp.plants.resolve): the
    time step, the kwargs, the state and control dimensions, and start boxes against a state
    setter. Without a plant (``data.source`` and no ``env.id``) only the time step is settled."""
    from snocp.plants import PlantError, resolve

    shown, env = problem.path, problem.env
    if env.id is None:
        dt = env.dt
        if dt is None:
            from snocp.logs import load_log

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
    import gymnasium as gym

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
