"""The approach reference of ``ocp.approach_time``: a path from the start state to the goal.

Without it every node of every step's OCP tracks the goal itself, so the first steps ask for
the whole distance at once; on a chain of links that drives the inner joints at full torque and
throws the outer ones, whose weaker motors then spend the episode catching up. With it the
episode's reference moves every state entry along the minimum-jerk profile

    r(t) = x0 + (g - x0) s(t / T),   s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,

from the start state x0 (measured at the first step) to the goal g in T = ``approach_time``
seconds (zero velocity and acceleration of s at both ends), and stays at g afterwards. Node k of
step t tracks r at step t + k (:meth:`snocp.control.mpc.MPCController.target`). The path is
straight in the state coordinates: entries listed in ``task.angle_indices`` are interpolated
as they are, and the cost's own wrapping (``ocp.wrap_angles``) compares them.
"""

from __future__ import annotations

import numpy as np


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on tau clipped to [0, 1]: 0 -> 1 with zero slope
    and curvature at both ends."""
    tau = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def approach_reference(x0: np.ndarray, goal: np.ndarray, steps: int) -> np.ndarray:
    """(nx, steps + 1): column t is the reference at step t, from ``x0`` (t = 0) to ``goal``
    (t = ``steps``) along :func:`minimum_jerk`."""
    if steps < 1:
        raise ValueError(f"approach steps: expected a positive integer, got {steps}")
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    goal = np.asarray(goal, dtype=float).reshape(-1)
    s = minimum_jerk(np.arange(steps + 1) / steps)
    return x0[:, None] + (goal - x0)[:, None] * s[None, :]
