"""The parsers of the sections that say what is controlled, how, and how it is judged: ``task``
(the goal), ``ocp`` (the optimal control problem, its plan and costs), ``structured`` (the
structured mode's SQP), ``evaluation`` (the episodes and their success) and ``mppi``. Each takes
the file's top-level reader and what it depends on, and returns the section's dataclass."""

from __future__ import annotations

import difflib
import math
from typing import Any

from snocp.problem.reader import _check_bounds, _Reader, _show
from snocp.problem.schema import (
    FALLBACK_TANGENTS,
    FD_METHODS,
    LQR_TERMINAL,
    MODES,
    MPPI_VARIANT_KEYS,
    MPPI_VARIANTS,
    NLP_SOLVERS,
    QP_SOLVERS,
    STRUCTURED_METHODS,
    SUCCESS_KINDS,
    EnvConfig,
    EvaluationConfig,
    MPPIConfig,
    OCPConfig,
    PlanConfig,
    StructuredConfig,
    SuccessConfig,
    TaskConfig,
    kmppi_support_pts,
)
from snocp.problem.solver_options import (
    MAX_KERNEL_CONDITION,
    _fatrop_options,
    _ipopt_options,
    _kernel_condition,
    _qp_options,
    _spacing,
)

TASK_KEYS = ("goal_state", "goal_indices", "angle_indices")
OCP_KEYS = (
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
    "approach_time",
)
PLAN_KEYS = ("steps", "iterations", "replan_every", "Q", "R", "Q_terminal", "track_controls", "control_scale")
STRUCTURED_KEYS = (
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
)
EVALUATION_KEYS = (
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
)
SUCCESS_KEYS = ("kind", "tolerance", "hold_time")
MPPI_KEYS = (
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
)


def parse_task(top: _Reader) -> TaskConfig:
    """``task``: the goal state (its length is the state's size), the goal's varying entries and
    the angles."""
    t = top.section("task", TASK_KEYS, schema=TaskConfig)
    goal_state = t.vector("goal_state")
    nx = len(goal_state)
    # A goal of the wrong length would otherwise be reported at the first state vector read.
    ocp_raw = top.data.get("ocp") if isinstance(top.data.get("ocp"), dict) else {}
    state_keys = [k for k in ("Q", "Q_terminal", "x_lower", "x_upper") if isinstance(ocp_raw.get(k), list)]
    lengths = {len(ocp_raw[k]) for k in state_keys}
    if len(state_keys) >= 2 and len(lengths) == 1 and nx not in lengths:
        raise t.error(
            "goal_state", f"expected {lengths.pop()} entries (as {', '.join('ocp.' + k for k in state_keys)}), got {nx}"
        )
    return TaskConfig(
        goal_state=goal_state, goal_indices=t.indices("goal_indices", nx), angle_indices=t.indices("angle_indices", nx)
    )


def parse_ocp(top: _Reader, task: TaskConfig) -> OCPConfig:
    """``ocp``: the horizon, weights, bounds (their length is the control's size), the solvers'
    options, the user's costs and the plan."""
    nx = len(task.goal_state)
    o = top.section("ocp", OCP_KEYS, schema=OCPConfig)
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
        plan=_parse_plan(o, nx, nu),
        approach_time=o.float("approach_time", positive=True),
    )
    if ocp.approach_time is not None and ocp.plan is not None:
        raise o.error("approach_time", "not with ocp.plan: the episode's plan is its reference")
    if ocp.wrap_angles and not task.angle_indices:
        raise o.error("wrap_angles", "task.angle_indices is empty: no angle to wrap")
    if ocp.Q_terminal == LQR_TERMINAL:
        if ocp.stage_cost is not None:
            raise o.error("Q_terminal", f"{LQR_TERMINAL} needs the built-in cost (Q, R): ocp.stage_cost is set")
        if min(ocp.R) <= 0:
            raise o.error("Q_terminal", f"{LQR_TERMINAL} needs every entry of ocp.R > 0, got {min(ocp.R)}")
    return ocp


def _terminal_weight(o: _Reader, nx: int) -> tuple | str:
    """ocp.Q_terminal: a diagonal, or ``lqr`` (the LQR cost-to-go of the model at the goal)."""
    v = o.get("Q_terminal")
    if isinstance(v, str):
        if v != LQR_TERMINAL:
            raise o.error("Q_terminal", f"expected a list of {nx} numbers >= 0 or '{LQR_TERMINAL}', got {_show(v)}")
        return v
    return o.vector("Q_terminal", nx, minimum=0.0)


def _function_ref(r: _Reader, key: str) -> Any:
    """A cost function: 'module:function' / 'file.py:function' (checked when the cost is built), or
    in Python the function itself."""
    v = r.get(key)
    if v is None or callable(v):
        return v
    if not isinstance(v, str) or v.count(":") < 1 or not v.rpartition(":")[2]:
        raise r.error(key, f"expected 'module:function' (or 'file.py:function'), got {_show(v)}")
    return v


def _parse_plan(o: _Reader, nx: int, nu: int) -> PlanConfig | None:
    """``ocp.plan`` (absent or null: none); its own weights only for the built-in cost."""
    if o.get("plan") is None:
        return None
    p = o.section("plan", PLAN_KEYS, schema=PlanConfig)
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
        control_scale=p.float("control_scale", positive=True, maximum=1.0),
        **weights,
    )


def parse_structured(top: _Reader, nx: int) -> StructuredConfig:
    """``structured``: the structured mode's SQP on the model's A, B, its fallback and its QPs."""
    s = top.section("structured", STRUCTURED_KEYS, required=False, schema=StructuredConfig)
    return StructuredConfig(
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


def parse_evaluation(top: _Reader, env: EnvConfig, task: TaskConfig) -> EvaluationConfig:
    """``evaluation``: the episodes, the modes and the success criterion; without a plant (no
    ``env.id``) optional, as the user's own loop runs the model."""
    nx = len(task.goal_state)
    plantless = env.id is None  # a model from a log, driven by the user's own loop: no episodes here
    ev = top.section("evaluation", EVALUATION_KEYS, required=not plantless, schema=EvaluationConfig)
    modes = _modes(ev)
    sc = ev.section("success", SUCCESS_KEYS, required=not plantless, schema=SuccessConfig)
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
        modes=modes,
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
    return evaluation


def _modes(ev: _Reader) -> tuple:
    """``evaluation.modes``: a non-empty list of distinct modes (snocp.problem.modes)."""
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
    return tuple(modes)


def parse_mppi(top: _Reader, nu: int, ocp_horizon: int) -> MPPIConfig:
    """The ``mppi`` section (absent: the defaults). The variant's own knobs are refused for another
    variant (they would do nothing); KMPPI's control points fit in its horizon, and its kernel
    width leaves their kernel matrix invertible."""
    mp = top.section("mppi", MPPI_KEYS, required=False, schema=MPPIConfig)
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
