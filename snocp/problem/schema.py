"""The problem-file schema: one frozen dataclass per section of a problem file, each field with its
default (the one place it is written, :func:`default`), the choice tuples and :class:`ConfigError`.

A problem file is YAML with the sections ``env``, ``data``, ``model``, ``train``, ``ocp``,
``structured``, ``task``, ``evaluation`` and ``mppi`` (see ``docs/pipeline.md``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from snocp.problem.hashing import _field_default, _jsonable
from snocp.problem.modes import MODE_NAMES as MODES  # noqa: F401  (the one table of modes)

ACTIVATIONS = ("tanh", "relu", "softplus", "sigmoid")
LQR_TERMINAL = "lqr"  # ocp.Q_terminal: P of the LQR of the model linearised at the goal (api.terminal_weight)
SUCCESS_KINDS = ("final_state", "hold", "terminated")
STRUCTURED_METHODS = ("ltv", "nlp")
QP_SOLVERS = ("ipopt", "hpipm")
FALLBACK_TANGENTS = ("exact", "lagged")  # structured.fallback_tangent (snocp.control.fallback)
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


# ----------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class EnvConfig:
    id: str | None  # None: no plant (a model learned from a log only)
    dt: float | None  # None until resolved from the env (see snocp.plants.registry)
    kwargs: dict = field(default_factory=dict)
    imports: tuple = field(default=(), metadata={"hash_if_set": True})  # modules imported first
    entry_point: str | None = field(default=None, metadata={"hash_if_set": True})
    state_labels: tuple = field(default=(), metadata={"hash_if_set": True})
    control_labels: tuple = field(default=(), metadata={"hash_if_set": True})


@dataclass(frozen=True)
class AggregationConfig:
    """``data.aggregation``: rounds of closed-loop data after the random-control data (snocp.runs.aggregate)."""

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
    # Which model the problem uses: "last" (the last round's); "best": the one whose closed loop
    # did best (the next round's episodes; for the last round's, one more batch of episodes run
    # only to measure it); "monotone": each round's model scored on one fixed, noise-free set of
    # ``episodes`` episodes (seed ``seed``) replaces the incumbent only if at least as good there,
    # and the next round collects with the incumbent (snocp.runs.selection). In the rounds' hash
    # only as "monotone" (the others pick among the same rounds).
    select: str = "monotone"
    # Each closed-loop sample is drawn this many times per retraining epoch (1: as often as a random-
    # control one): the rounds' data is a few per cent of the samples but is where the MPC drives
    repeat: int = field(default=1, metadata={"hash_if_set": True})
    # ``select: monotone``'s selection set: this many episodes (None = ``episodes``). A set the
    # rounds' models all finish (20/20) cannot tell them apart; a larger one costs one batch of
    # noise-free episodes per round
    selection_episodes: int | None = field(default=None, metadata={"hash_if_set": True})
    # This fraction of each round's episodes (from round 2 on) starts at a state of the earlier
    # rounds' closed loops instead of the start box (the goal still from the goal box): the
    # closed loop's own states, where an unstable or heavy plant goes and random starts seldom are.
    # With start_weights "disagreement" (train.members > 1) a state is drawn with a weight of the
    # members' disagreement on xdot there (PETS's epistemic spread), else uniformly.
    closed_loop_starts: float = field(default=0.0, metadata={"hash_if_set": True})
    start_weights: str = field(default="uniform", metadata={"hash_if_set": True})
    # ``controller``: the ocp and structured fields the rounds' episodes (and the selection set's)
    # run with instead of the file's, e.g. a livelier exploration controller than the one deployed.
    # Not in the aggregation's own entry of the rounds' hash: the controller the rounds ran is
    # (snocp.runs.aggregate.loop_blob), so rounds that ran the same controller stay shared.
    controller: RoundsController | None = field(default=None, metadata={"own_hash": True})
    # Processes that run each round's episodes (and the selection set's) side by side; not in
    # any hash: every episode is seeded by its round and index, so they are the same episodes
    processes: int = field(default=1, metadata={"unhashed": True})


@dataclass(frozen=True)
class RoundsController:
    """``data.aggregation.controller``: the ``ocp`` and ``structured`` sections the rounds run,
    each the file's section with the fields given here replaced (None: the file's own)."""

    ocp: OCPConfig | None = None
    structured: StructuredConfig | None = None


SELECT = ("last", "best", "monotone")
START_WEIGHTS = ("uniform", "disagreement")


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
    # (snocp.runs.aggregate), so the random-control data and first model stay shared with and without it.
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
    # the model is their mean, one structured net of K times the width (snocp.model.net.EnsembleDynamics)
    ensemble: int = field(default=1, metadata={"hash_if_set": True})
    # True: the subnets learn A, B around the least-squares linear model, on standardized inputs
    # (snocp.model.net.linear_normalization); folded into a plain net for the export
    normalize: bool = field(default=False, metadata={"hash_if_set": True})
    # State entries whose columns of A are zero: the drift does not grow with their offset (a
    # mechanism without gravity or springs: at rest, whatever its angles, it stays at rest). A
    # structural prior of grey-box identification; with ``normalize`` (snocp.model.net.linear_normalization)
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
    # (snocp.model.train.rollout_loss), times rollout_weight; 1 = the one-step loss only (the paper's)
    rollout_steps: int = field(default=1, metadata={"hash_if_set": True})
    rollout_weight: float = field(default=1.0, metadata={"hash_if_set": True})
    # w > 0: add w * the one-step error in control space (snocp.model.train.control_loss) on the xdot rows
    # control_loss_rows (one per control, e.g. the accelerations), so that directions in which the
    # controls barely move the system are fit as closely as the others
    control_loss_weight: float = field(default=0.0, metadata={"hash_if_set": True})
    control_loss_rows: tuple | None = field(default=None, metadata={"hash_if_set": True})
    # A number: Adam's rate decays from lr to lr_final over each fit's epochs on a half cosine
    # (the last epoch at lr_final); None = the constant lr (snocp.model.train.epoch_lr)
    lr_final: float | None = field(default=None, metadata={"hash_if_set": True})
    # Decoupled weight decay (AdamW) of every weight, per step lr * weight_decay. With
    # model.normalize the zero net is the least-squares linear model, so the decay pulls A, B
    # toward it; 0 = plain Adam (snocp.model.train.fit)
    weight_decay: float = field(default=0.0, metadata={"hash_if_set": True})
    # The floating-point type of the training ("float64" | "float32"): float32 fits about twice as
    # fast on a CPU; the checkpoint is float64 either way (the export and the MPC always are)
    precision: str = field(default="float64", metadata={"hash_if_set": True})
    # K > 1: K models fitted independently, with the seeds seed, seed + 1, ..., each its own initial
    # weights, batches and train/validation split, and averaged into one structured net (snocp.model.members)
    members: int = field(default=1, metadata={"hash_if_set": True})
    processes: int = 1  # processes that fit the members side by side (not in the hash: same result)
    # Where the fit runs: "auto" (a GPU when torch.cuda.is_available(), else the CPU), "cpu",
    # "cuda" or "cuda:N" (snocp.model.train.train_device). Not in any hash (metadata "unhashed"): a
    # model trained on a GPU is the same cache entry as one trained on the CPU (the same data,
    # initial weights and batches; its float rounding differs), and a GPU-trained cache is reused by
    # a run on a machine without one. The checkpoint records the device that trained it ("device").
    device: str = field(default="auto", metadata={"unhashed": True})


@dataclass(frozen=True)
class PlanConfig:
    """``ocp.plan``: at an episode's first step (and every ``replan_every`` steps), one plan over
    the rest of the episode (the same mode's solver, converged), which the receding-horizon OCP
    then tracks node by node (snocp.control.plan, snocp.control.mpc): a short horizon that follows a long plan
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
    # the plan's control bounds shrunk about their midpoint to this fraction of their half-width,
    # so that the tracker keeps the rest for its feedback
    control_scale: float = field(default=1.0, metadata={"hash_if_set": True})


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
    # Seconds in which each episode's reference moves from the start state to the goal along a
    # minimum-jerk path (snocp.control.approach); None: every node's goal is the goal
    approach_time: float | None = field(default=None, metadata={"hash_if_set": True})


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
    qp_solver: str = "ipopt"  # the LTV QPs' solver: "ipopt" or "hpipm" (snocp.control.qp, stage-structured)
    qp_options: dict = field(default_factory=dict)  # hpipm: {"inf": ..., "hpipm": {mode, iter_max, ...}}
    # Offset-free MPC: a constant disturbance on xdot, filtered from the one-step prediction
    # errors (gain, 0 = off), on these state entries (None = all). Hashed only if set, so the
    # cached aggregation rounds (whose hash covers the structured section) stay valid.
    disturbance_gain: float = field(default=0.0, metadata={"hash_if_set": True})
    disturbance_indices: tuple | None = field(default=None, metadata={"hash_if_set": True})
    # The stage cost on u - u_s, u_s the control that holds the goal under the model plus the
    # disturbance estimate (offset-free MPC's target calculation; snocp.control.estimator.OffsetFree.steady_control)
    target_control: bool = field(default=False, metadata={"hash_if_set": True})


@dataclass(frozen=True)
class MPPIConfig:
    num_samples: int = 500
    lambda_: float = 1.0
    noise_sigma: tuple | None = None  # per control; None = a quarter of the control range
    horizon: int | None = None  # None = ocp.horizon
    seed: int = 0
    # pytorch-mppi's other knobs (snocp.control.mppi.MPPIController; each default is the plain MPPI of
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
    plant: Any = None  # snocp.PlantSetup once resolved; None without a plant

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


def default(section: type, name: str) -> Any:
    """The default of field ``name`` of the section dataclass ``section`` (e.g.
    ``default(StructuredConfig, "fallback_hold")``), or ``...`` for a field the file must give:
    the one place each problem-file default is written."""
    fields = {f.name: f for f in dataclasses.fields(section)}
    if name not in fields:
        raise KeyError(f"{section.__name__} has no field {name!r}")
    return _field_default(fields[name])


def kmppi_support_pts(num_support_pts: int | None, horizon: int) -> int:
    """KMPPI's control points: ``mppi.num_support_pts``, or by default half the horizon's steps
    (pytorch-mppi's horizon // 2, at least 1 for a 1-step horizon)."""
    return int(num_support_pts) if num_support_pts else max(1, horizon // 2)
