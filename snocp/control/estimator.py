"""Offset-free MPC: a constant disturbance on xdot estimated from the one-step prediction errors,
and the steady-state control that holds the goal under the model plus that disturbance.

``structured.disturbance_gain`` g > 0 makes the MPC offset-free: a constant additive disturbance d
on the learned xdot, estimated at every step from the last step's one-step prediction error,

    d <- (1 - g) d + g ((x - x_prev) / dt - f(x_prev, u_prev))

(on the ``disturbance_indices`` entries of the state, None: all; the others stay 0), is added to
f along the whole horizon by the controller that plans with it (the SQP: its QP's F_bar and the
merit's gaps). d starts at 0 in every episode.

``structured.target_control``: the stage cost on u - u_s instead of u, u_s the control that holds
the goal under the model plus d (offset-free MPC's target calculation, :meth:`OffsetFree.steady_control`).

An :class:`OffsetFree` is the ``estimator`` of an :class:`snocp.control.mpc.MPCController`, which
runs it before each step's solve. It sees the model only through a :data:`PointModel`, so any
controller that can evaluate its model's xdot and df/du at a point can carry one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from snocp.control.ocp import OCPSpec
from snocp.problem import StructuredConfig, default

# (X (nx, 2), U (nu, 2)) -> (f (nx, 2), df/du (2, nx, nu)): the model's xdot and control Jacobian
# at two columns (the pair pass the SQP also uses at the ends of a shifted plan), without d.
PointModel = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


class Transition(Protocol):
    """The last step's record as the estimate reads it (``snocp.control.mpc.StepRecord``)."""

    x: np.ndarray
    u: np.ndarray


@dataclass(frozen=True)
class OffsetFreeOptions:
    """The ``structured`` section's offset-free settings; the defaults are the schema's."""

    disturbance_gain: float = default(StructuredConfig, "disturbance_gain")
    disturbance_indices: tuple | None = default(StructuredConfig, "disturbance_indices")
    target_control: bool = default(StructuredConfig, "target_control")

    @classmethod
    def from_config(cls, structured: StructuredConfig) -> OffsetFreeOptions:
        return cls(
            disturbance_gain=structured.disturbance_gain,
            disturbance_indices=structured.disturbance_indices,
            target_control=structured.target_control,
        )


class OffsetFree:
    """The disturbance estimate ``d`` (nx,) and the steady-state control of one controller."""

    def __init__(self, spec: OCPSpec, options: OffsetFreeOptions, model: PointModel):
        self.spec, self.options, self.model = spec, options, model
        self.gain = float(options.disturbance_gain)
        self.mask = np.ones(spec.nx)  # 1 on the rows that carry a disturbance
        if options.disturbance_indices is not None:
            self.mask = np.zeros(spec.nx)
            self.mask[list(options.disturbance_indices)] = 1.0
        self.d = np.zeros(spec.nx)  # the disturbance estimate added to the model's xdot

    @property
    def active(self) -> bool:
        """Whether d is estimated (and added to the model's xdot): a positive gain."""
        return self.gain > 0

    def reset(self) -> None:
        self.d = np.zeros(self.spec.nx)

    def add(self, F: np.ndarray) -> np.ndarray:
        """The model's xdot F (nx, K) plus d at every column (F itself when no d is estimated)."""
        return F + self.d[:, None] if self.active else F

    def update(self, x: np.ndarray, previous: Transition | None) -> None:
        """The filtered one-step prediction error of the last step's transition, ``previous``
        (its state and applied control) to the measured ``x`` (None: the episode's first step)."""
        if not self.active or previous is None:
            return
        X2, U2 = np.tile(previous.x.reshape(-1, 1), (1, 2)), np.tile(previous.u.reshape(-1, 1), (1, 2))
        f = self.model(X2, U2)[0][:, 0]
        r = (x - previous.x) / self.spec.dt - f
        if np.all(np.isfinite(r)):
            self.d = (1.0 - self.gain) * self.d + self.gain * self.mask * r

    def steady_control(self, goal: np.ndarray, iterations: int = 3) -> np.ndarray:
        """The control that holds ``goal`` under the model plus the disturbance estimate
        (``structured.target_control``; offset-free MPC's target calculation): u_s minimising
        ||f(goal, u_s) + d||^2 on the disturbance rows (all rows without ``disturbance_indices``),
        by Gauss-Newton on B from u = 0 (one step is exact for a control-affine model), clipped to
        the control bounds. Costing u - u_s instead of u, the OCP no longer trades the goal against
        the torque that holding it takes (a push, a learned spring): on the 10-link chain, with d
        on every row, the final error median over 80 held-out episodes went 0.0259 -> 0.0154
        (docs/studies/chain-n10.md)."""
        rows = np.flatnonzero(self.mask)
        X2 = np.tile(goal.reshape(-1, 1), (1, 2))
        u = np.zeros(self.spec.nu)
        for _ in range(iterations):
            U2 = np.tile(u.reshape(-1, 1), (1, 2))
            F, B = self.model(X2, U2)
            F = self.add(F)
            step = np.linalg.lstsq(B[0][rows], F[rows, 0], rcond=None)[0]
            u_next = np.clip(u - step, self.spec.u_lower, self.spec.u_upper)
            if not np.all(np.isfinite(u_next)):
                return u
            done = np.max(np.abs(u_next - u)) <= 1e-9 * (1.0 + np.max(np.abs(u)))
            u = u_next
            if done:
                break
        return u
