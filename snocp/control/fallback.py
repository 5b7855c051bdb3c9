"""The structured SQP's globalisation: the exact-tangent fallback and its hold.

The fixed points of the SQP on the learned A, B are not KKT points of the learned OCP
(docs/studies/structured-sqp.md). With ``structured.exact_fallback`` the structured SQP also holds
the exact tangent J = (df/dx, df/du) and switches to it for the rest of an MPC step once an
iteration on A, B stalls (its line search finds no merit decrease, or its step is not at most
``stall_ratio`` times the previous one), and for the next ``fallback_hold`` MPC steps (then A, B
are tried again). Each stall of A, B in a row doubles that hold, up to ``fallback_hold_max`` steps
(None: no doubling); a step on A, B without a stall resets it.

``fallback_tangent``: the fallback's QP Jacobian. "exact": J at every iterate. "lagged" (the
default): A, B at the iterate plus the correction E = J - [A B] from the last exact evaluation
(the trial points on the cheap A, B pass; E moves with the plan's nodes from step to step like the
linearisation itself); J is evaluated again where an iteration on the corrected tangent stalls (by
the same test as on A, B), so the iteration only relies on E where it contracts, and near a fixed
point the exact merit's line search fails on a stale E and re-takes J. ``gap_retry`` (lagged):
when a hold ends, A, B are retried only if the relative gap ||E||_F / ||J||_F along the plan at
the last exact evaluation is at most ``stall_ratio`` (the contraction the stall test demands);
otherwise J is re-taken at the shifted plan and the hold starts again, a stall predicted instead
of paid for.

:class:`Fallback` is that state: the hold, the next hold, and the lagged correction with the
nodes it was taken at. The SQP (:mod:`snocp.control.sqp`) asks it at the start of each MPC step
which tangent to start on, and tells it of each stall.
"""

from __future__ import annotations

import numpy as np

from snocp.control.ocp import Linearization, Plan
from snocp.problem import FALLBACK_TANGENTS

Correction = tuple[np.ndarray, np.ndarray]  # J - [A B] along the plan: (N, nx, nx), (N, nx, nu)
Nodes = tuple[np.ndarray, np.ndarray]  # the plan's nodes a correction was taken at: X (nx, N), U (nu, N)


class Fallback:
    """When the SQP linearises on the exact tangent instead of A, B (module docstring)."""

    def __init__(self, hold: int, hold_max: int | None, tangent: str, stall_ratio: float, gap_retry: bool):
        if tangent not in FALLBACK_TANGENTS:
            raise ValueError(f"SQPController: fallback_tangent must be one of {FALLBACK_TANGENTS}, got {tangent!r}")
        self.base_hold = hold  # the hold after a first stall
        self.hold_max = max(hold, hold_max or 0)
        self.tangent = tangent
        self.lagged = tangent == "lagged"
        self.stall_ratio, self.gap_retry = stall_ratio, gap_retry
        self.hold = 0  # MPC steps still to start on the fallback (exact or lagged tangent)
        self.next_hold = hold  # the hold after the next stall
        self.E: Correction | None = None  # lagged: J - [A B] along the plan ...
        self.E_at: Nodes | None = None  # ... and the nodes it was taken at
        self.gap: float | None = None  # lagged: ||J - [A B]|| / ||J|| along the plan at the last J

    def reset(self) -> None:
        self.hold = 0
        self.next_hold = self.base_hold
        self.E = self.E_at = None
        self.gap = None

    def begin(self, available: bool) -> tuple[bool, bool, tuple[Correction, Nodes] | None]:
        """The start of an MPC step (``available``: the SQP holds an exact tangent): whether it
        starts on the fallback, whether J is to be re-taken first, and the last step's correction
        (taken out: the step puts it back, shifted, only where it continues from the last plan)."""
        exact = available and self.hold > 0
        predicted = (
            available
            and self.lagged
            and not exact
            and self.gap_retry
            and self.E is not None
            and self.gap is not None
            and self.gap > self.stall_ratio
        )
        # predicted: the hold is over, but A, B were as far from J as the stall test tolerates at
        # the last J (relative gap > stall_ratio, the contraction the SQP demands): a retry on A, B
        # is predicted to stall, so hold again, with J re-taken here instead of after a stall.
        self.hold = max(0, self.hold - 1)
        if predicted:
            self.stalled()
        kept = (self.E, self.E_at) if self.E is not None and self.E_at is not None else None
        self.E = self.E_at = None
        return exact or predicted, predicted, kept

    def stalled(self) -> None:
        """A stall on A, B (or one predicted): hold the fallback, and double the next hold."""
        self.hold = self.next_hold
        self.next_hold = min(2 * self.next_hold, self.hold_max)

    def settled(self) -> None:
        """A step on A, B without a stall: the next hold is the first one again."""
        self.next_hold = self.base_hold

    def take(self, J: Linearization, ab: Linearization, plan: Plan) -> None:
        """Lagged: the correction J - [A B] at the plan (J and ``ab`` its two linearisations)."""
        N = plan.U.shape[1]
        self.E = (J[3] - ab[3], J[4] - ab[4])
        self.E_at = (plan.X[:, :N].copy(), plan.U.copy())
        gap = np.sqrt(np.sum(self.E[0] ** 2) + np.sum(self.E[1] ** 2))
        self.gap = float(gap / max(np.sqrt(np.sum(J[3] ** 2) + np.sum(J[4] ** 2)), 1e-300))

    def corrected(self, ab: Linearization) -> Linearization:
        """A, B at the plan plus the lagged correction: J at the nodes it was taken at, moved by
        the change of A, B since (f itself is the learned model's, exact)."""
        if self.E is None:
            raise RuntimeError("Fallback.corrected: no correction taken")
        X, U, F, A, B = ab
        return X, U, F, A + self.E[0], B + self.E[1]

    def drift(self, plan: Plan) -> float:
        """How far the plan's nodes are from those the correction was taken at (inf-norm)."""
        if self.E_at is None:
            return np.inf
        N = self.E_at[0].shape[1]
        return max(np.max(np.abs(plan.X[:, :N] - self.E_at[0])), np.max(np.abs(plan.U - self.E_at[1])))


def shifted_correction(E: Correction, E_at: Nodes) -> tuple[Correction, Nodes]:
    """The correction for the shifted plan: it rides along with the nodes it was taken at
    (node k of the shifted plan is node k + 1 of the last), the two new nodes copying their
    neighbours' (their linearisation itself is exact: the SQP's shifted linearisation)."""
    return (
        (np.concatenate([E[0][1:], E[0][-1:]]), np.concatenate([E[1][1:], E[1][-1:]])),
        (np.hstack([E_at[0][:, 1:], E_at[0][:, -1:]]), np.hstack([E_at[1][:, 1:], E_at[1][:, -1:]])),
    )
