"""The vocabulary of modes: each mode's name, what it is, its derivative source, what it needs,
whether ``compare`` runs it, and its plot colour. The schema, ``compare``, the plots and the CLI read
this table; :mod:`snocp.control.factory` builds each mode's controller (one builder per name).

Two words, two vocabularies. A *mode* is a controller (``structured``, ``autodiff_sqp``, ...). A
*derivative source* (:data:`DERIVATIVES`) is where df/dx, df/du come from: ``structured`` (the
subnets' A, B), ``autodiff`` (CasADi's exact Jacobian of the network), ``fd`` (finite
differences), ``true`` (the plant's equations) or ``none`` (sampling needs none). Three modes are
named after the source they run IPOPT with.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

DERIVATIVES: tuple[str, ...] = ("structured", "autodiff", "fd", "true", "none")
SOLVERS: tuple[str, ...] = ("sqp", "nlp", "sampling")  # the structured SQP, IPOPT/fatrop on the NLP, MPPI


@dataclass(frozen=True)
class Mode:
    name: str
    doc: str
    color: str
    derivatives: str  # one of DERIVATIVES
    solver: str  # one of SOLVERS (structured: structured.method chooses sqp or nlp)
    needs_oracle: bool = False  # the plant's true dynamics (Plant.vector_field)
    needs_checkpoint: bool = False  # the torch model itself (not only its CasADi export)
    in_compare: bool = True

    @property
    def iterates(self) -> bool:
        """Whether its step time is spent in a Newton-type solver (its iterations are counted)."""
        return self.solver != "sampling"


_TABLE = (
    Mode(
        "structured",
        "the paper's method: an SQP whose QP constraint Jacobians are the learned A, B "
        "(structured.method nlp: IPOPT on the NLP with A, B as its Jacobian)",
        "tab:red",
        "structured",
        "sqp",
    ),
    Mode(
        "autodiff_sqp",
        "the same SQP linearised with the network's exact Jacobian (CasADi autodiff)",
        "tab:olive",
        "autodiff",
        "sqp",
    ),
    Mode("fd_sqp", "the same SQP linearised with finite-difference Jacobians", "tab:cyan", "fd", "sqp"),
    Mode("autodiff", "IPOPT on the full NLP, exact derivatives by autodiff", "tab:blue", "autodiff", "nlp"),
    Mode("fd", "IPOPT on the full NLP, finite-difference derivatives, quasi-Newton Hessian", "tab:green", "fd", "nlp"),
    Mode(
        "structured_nlp",
        "IPOPT on the full NLP with A, B as its constraint Jacobian (the paper taken literally)",
        "tab:orange",
        "structured",
        "nlp",
        in_compare=False,
    ),
    Mode(
        "oracle",
        "the same OCP on the plant's true equations (a Plant with a vector_field)",
        "tab:purple",
        "true",
        "nlp",
        needs_oracle=True,
    ),
    Mode(
        "oracle_sqp",
        "the structured section's SQP on the plant's true equations (their one-step map, linearised "
        "by the zero-order hold of the vector field's Jacobian): the controller with an exact model",
        "tab:pink",
        "true",
        "sqp",
        needs_oracle=True,
        in_compare=False,
    ),
    Mode(
        "mppi",
        "sampling MPC (pytorch-mppi) on the learned torch model, the same cost",
        "tab:brown",
        "none",
        "sampling",
        needs_checkpoint=True,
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
