"""``ocp.plan``: plan the rest of the episode, then track it.

A receding-horizon OCP of a few steps heads for the goal from wherever the plant is; on a system
whose parts must move in order (the N-link chain: the weak outer joints cannot hold against a
base that rushes), that greedy start can leave a goal out of reach. The planner solves one OCP
over the rest of the episode instead (the same mode's solver and derivatives, converged, with the
plan's own weights), and the MPC tracks that plan node by node (``MPCController.target``). With
``replan_every`` K it plans again from the measured state every K steps, over the steps that
remain, warm-started from the last plan, so that a learned model's long open-loop plan, which
drifts from the plant, is corrected (on the 10-link chain it did not help: docs/studies/chain-n10.md).

With ``track_controls`` the tracker also takes the plan's controls as its control reference: its
stage cost is l(x, u - u_plan, x_plan), so the plan's torques are fed forward and the OCP costs
only the correction (without it, u' R u pulls every control toward zero, away from the plan's). On
the 10-link chain's exact plans, a tracker with the true f and A and the learned B follows 9 of 10
with it and 5 without; the learned f's errors along fast plans it does not fix (docs/studies/chain-n10.md).

The planner of each length is built once (``build(steps)``, from ``api.make_mpc``) and kept.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from snocp.control.ocp import Plan
from snocp.problem.schema import PlanConfig, default


class _Solved(Protocol):
    """A step's record as the planner reads it (``snocp.control.mpc.StepRecord``)."""

    fallback: bool
    solver_time: float
    iterations: int
    converged: bool


class _Held(Protocol):
    plan: Plan | None  # the plan the controller holds after a step


class Planner(Protocol):
    """The controller that makes a plan (an ``snocp.control.mpc.MPCController`` of the plan's OCP)."""

    @property
    def memory(self) -> _Held: ...

    @property
    def records(self) -> Sequence[_Solved]: ...

    def reset(self, goal: np.ndarray, reference: np.ndarray | None = None, guess: Plan | None = None) -> None: ...

    def __call__(self, x: np.ndarray) -> np.ndarray: ...


class EpisodePlanner:
    """Plans of the rest of an episode of ``steps`` steps: at step 0, and every ``replan_every``
    steps while at least ``min_steps`` remain (None: at step 0 only)."""

    def __init__(
        self,
        build: Callable[[int], Planner],
        steps: int,
        replan_every: int | None = default(PlanConfig, "replan_every"),
        min_steps: int = 1,
        track_controls: bool = default(PlanConfig, "track_controls"),
    ):
        self.build, self.steps, self.replan_every, self.min_steps = build, int(steps), replan_every, int(min_steps)
        self.track_controls = track_controls  # the tracker's control cost on u - u_plan, not on u
        self._planners: dict[int, Planner] = {}
        self.last: Planner | None = None  # the controller of the last plan (its records, its plan)

    def due(self, t: int) -> bool:
        if t == 0:
            return True
        every = self.replan_every
        return every is not None and every != 0 and t % every == 0 and self.steps - t >= self.min_steps

    def planner(self, n: int) -> Planner:
        """The controller whose OCP spans n steps (built on first use)."""
        if n not in self._planners:
            self._planners[n] = self.build(n)
        return self._planners[n]

    def solve(
        self, x: np.ndarray, goal: np.ndarray, t: int, previous: Plan | None
    ) -> tuple[Plan | None, float, int, bool]:
        """The plan from x at step t to the episode's end, (nx, steps - t + 1) states and
        (nu, steps - t) controls, warm-started from ``previous`` (the episode's plan in episode
        time, its columns from t on); None if the solve failed. Also its solver time, iterations
        and whether it converged (its SQP's step below ``structured.step_tolerance``, IPOPT at its
        tolerance) before its iteration budget ran out."""
        n = self.steps - t
        mpc = self.last = self.planner(n)
        guess = None
        if previous is not None and previous.U.shape[1] >= self.steps:
            guess = Plan(previous.X[:, t : self.steps + 1].copy(), previous.U[:, t : self.steps].copy())
        mpc.reset(goal, guess=guess)
        mpc(x)
        rec = mpc.records[-1]
        return (None if rec.fallback else mpc.memory.plan), rec.solver_time, rec.iterations, rec.converged
