"""The one table of modes: each mode's name, what it is, how its controller is built, what it
needs, whether ``compare`` runs it, and its plot colour. ``config``, ``compare``, ``plots``, the
CLI and ``api.make_mpc`` all read it, so a new solver variant is one entry here.

Every controller follows one protocol (``snocp.control.mpc.MPCController`` and ``snocp.control.mppi``):
``reset(goal)``, ``__call__(x) -> u``, ``records`` (one ``StepRecord`` per step) and
``consecutive_failures``.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path


@dataclass(frozen=True)
class Mode:
    name: str
    doc: str
    color: str
    build: Callable  # (problem, export_dir, checkpoint) -> controller
    needs_oracle: bool = False  # the plant's true dynamics (Plant.vector_field)
    needs_checkpoint: bool = False  # the torch model itself (not only its CasADi export)
    in_compare: bool = True
    solver: str = "ipopt"  # what its step time is spent in: "ipopt" or "sampling"


# --------------------------------------------------------------------------------- builders
def _sqp(derivatives: str):
    """The SQP with the structured section's settings on one derivative source: the learned A, B
    ("AB"), or the exact tangent of the network by autodiff or finite differences."""

    def build(problem, export_dir: Path, checkpoint):
        from snocp.control.factory import ocp_spec
        from snocp.control.mpc import LTVController
        from snocp.model import export

        spec = ocp_spec(problem, export_dir)
        lin = export.load_function(Path(export_dir) / export.MODE_FILES[derivatives])
        if derivatives != "AB":
            lin = export.tangent_function(lin)
        st = problem.structured
        if st.ipopt is not None:
            spec = replace(spec, ipopt=dict(st.ipopt))
        exact = None
        if derivatives == "AB" and st.exact_fallback:
            # The globalisation of the structured SQP: the exact tangent where A, B stall
            # (docs/studies/structured-sqp.md).
            exact = export.tangent_function(export.load_function(Path(export_dir) / export.MODE_FILES["autodiff"]))
        # The horizon-wide passes batched (one pass of each subnet for all nodes), where the
        # weights are at hand; finite differences stay on the mapped function they difference.
        horizon_pass = exact_pass = None
        net = export.weights_of(export_dir, checkpoint)
        if net is not None:
            if derivatives == "AB":
                horizon_pass = export.ab_horizon_function(net, spec.horizon)
                exact_pass = export.tangent_horizon_function(net, spec.horizon) if exact is not None else None
            elif derivatives == "autodiff":
                horizon_pass = export.tangent_horizon_function(net, spec.horizon)
        return LTVController(
            spec,
            lin,
            st.sqp_iterations,
            st.step_tolerance,
            problem.model.state_offset,
            st.first_iterations,
            st.line_search,
            exact,
            st.stall_ratio,
            st.fallback_hold,
            st.qp_solver,
            st.qp_options,
            st.fallback_hold_max,
            AB_horizon=horizon_pass,
            exact_horizon=exact_pass,
            wrap_indices=problem.model.wrap_indices,
            disturbance_gain=st.disturbance_gain,
            disturbance_indices=st.disturbance_indices,
            fallback_tangent=st.fallback_tangent,
            target_control=st.target_control,
        )

    return build


def _nlp(function: str):
    """IPOPT on the full nonlinear NLP, with the derivatives the exported ``function`` carries."""

    def build(problem, export_dir: Path, checkpoint):
        from snocp.control.factory import ocp_spec
        from snocp.control.mpc import NLPController
        from snocp.model import export

        spec = ocp_spec(problem, export_dir)
        if function == "fd":
            # Finite differences give first derivatives; a Hessian by differencing them again is
            # neither accurate nor affordable, so fd pairs with IPOPT's quasi-Newton Hessian.
            # (IPOPT's quasi-Newton Hessian has no fatrop counterpart: fd stays on IPOPT.)
            spec = replace(spec, ipopt={**spec.ipopt, **problem.ocp.fd_ipopt}, solver="ipopt")
        return NLPController(spec, export.load_function(Path(export_dir) / export.MODE_FILES[function]))

    return build


def _structured(problem, export_dir: Path, checkpoint):
    method = problem.structured.method
    return (_sqp("AB") if method == "ltv" else _nlp("structured"))(problem, export_dir, checkpoint)


def _oracle(problem, export_dir: Path, checkpoint):
    from snocp.control.factory import ocp_spec, true_dynamics
    from snocp.control.mpc import NLPController

    # The plant's one-step map over dt as xdot, so the OCP's Euler step reproduces the plant.
    return NLPController(ocp_spec(problem, export_dir), true_dynamics(problem, problem.env.dt))


def _mppi(problem, export_dir: Path, checkpoint):
    from snocp.control.factory import ocp_spec
    from snocp.control.mppi import MPPIController
    from snocp.model.train import build_model

    if checkpoint is None:
        raise ValueError("mode mppi needs the trained checkpoint")
    mp = problem.mppi
    sigma = mp.noise_sigma or tuple(0.25 * (h - l) for l, h in zip(problem.ocp.u_lower, problem.ocp.u_upper))
    return MPPIController(
        ocp_spec(problem, export_dir),
        build_model(checkpoint),
        mp.num_samples,
        mp.lambda_,
        sigma,
        mp.horizon or problem.ocp.horizon,
        mp.seed,
        bound_penalty=mp.bound_penalty,
        terminal_weight=mp.terminal_weight,
        variant=mp.variant,
        sample_null_action=mp.sample_null_action,
        noise_abs_cost=mp.noise_abs_cost,
        iterations=mp.iterations,
        w_action_seq_cost=mp.w_action_seq_cost,
        delta_t=mp.delta_t,
        num_support_pts=mp.num_support_pts,
        kernel_sigma=mp.kernel_sigma,
    )


# --------------------------------------------------------------------------------- the table
_TABLE = (
    Mode(
        "structured",
        "the paper's method: an SQP whose QP constraint Jacobians are the learned A, B "
        "(structured.method nlp: IPOPT on the NLP with A, B as its Jacobian)",
        "tab:red",
        _structured,
    ),
    Mode(
        "autodiff_sqp",
        "the same SQP linearised with the network's exact Jacobian (CasADi autodiff)",
        "tab:olive",
        _sqp("autodiff"),
    ),
    Mode("fd_sqp", "the same SQP linearised with finite-difference Jacobians", "tab:cyan", _sqp("fd")),
    Mode("autodiff", "IPOPT on the full NLP, exact derivatives by autodiff", "tab:blue", _nlp("autodiff")),
    Mode("fd", "IPOPT on the full NLP, finite-difference derivatives, quasi-Newton Hessian", "tab:green", _nlp("fd")),
    Mode(
        "structured_nlp",
        "IPOPT on the full NLP with A, B as its constraint Jacobian (the paper taken literally)",
        "tab:orange",
        _nlp("structured"),
        in_compare=False,
    ),
    Mode(
        "oracle",
        "the same OCP on the plant's true equations (a Plant with a vector_field)",
        "tab:purple",
        _oracle,
        needs_oracle=True,
    ),
    Mode(
        "mppi",
        "sampling MPC (pytorch-mppi) on the learned torch model, the same cost",
        "tab:brown",
        _mppi,
        needs_checkpoint=True,
        solver="sampling",
    ),
)
MODES: dict[str, Mode] = {m.name: m for m in _TABLE}
MODE_NAMES: tuple[str, ...] = tuple(MODES)
COMPARE_MODES: tuple[str, ...] = tuple(m.name for m in _TABLE if m.in_compare)


def get(name: str) -> Mode:
    """The mode called ``name``; a ValueError with the closest valid name otherwise."""
    if name not in MODES:
        close = difflib.get_close_matches(str(name), MODE_NAMES, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ValueError(f"mode: expected one of {', '.join(MODE_NAMES)}, got {name!r}{hint}")
    return MODES[name]


def color(name: str) -> str | None:
    return MODES[name].color if name in MODES else None


def help_text() -> str:
    """One line per mode, for the CLI's help."""
    return "; ".join(f"{m.name}: {m.doc}" for m in _TABLE)
