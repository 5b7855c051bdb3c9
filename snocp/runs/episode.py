"""Episodes: a plant and a controller -> trajectories, success, and per-mode metrics.

Success is judged on the plant's own state, never on the model:

- ``final_state``: at the last step every state entry with a finite tolerance is within it of
  the goal (angles in ``task.angle_indices`` wrapped to [-pi, pi]);
- ``hold``: the same holds at every step of the final ``hold_time`` seconds and the plant did
  not terminate;
- ``terminated``: the plant itself signalled success by terminating (gymnasium's mountain car
  at its goal) within the step limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from snocp.control.factory import problem_cost
from snocp.data.collect import plant_state
from snocp.problem import Problem
from snocp.runs.controller import Controller


def make_plant(problem: Problem):
    """A fresh env of the problem's plant."""
    if problem.plant is None:
        raise ValueError(
            f"{problem.path}: env.id: this command runs the plant, and the problem names none "
            "(a model trained from data.source is used through snocp.load_controller)"
        )
    return problem.plant.make()


@dataclass
class Episode:
    """One episode of one mode: its start and goal, the plant's states ``X`` and the applied
    controls ``U``, the per-step ``records`` (:class:`snocp.control.mpc.StepRecord`), whether the plant
    terminated, the success judged on the plant's state, the final error, the closed-loop cost and
    the env's return; ``failed`` when too many solves in a row failed."""

    index: int
    mode: str
    x0: np.ndarray
    goal: np.ndarray
    X: np.ndarray  # (T+1, N) plant states
    U: np.ndarray  # (T, M) applied controls
    records: list
    terminated: bool
    success: bool
    final_error: float
    cost: float
    env_return: float
    failed: bool = False  # stopped early after too many failed solves


def wrapped_error(problem: Problem, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
    e = np.asarray(x, float) - goal
    for i in problem.task.angle_indices:
        e[..., i] = (e[..., i] + math.pi) % (2 * math.pi) - math.pi
    return e


def _within(problem: Problem, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
    tol = np.array(problem.evaluation.success.tolerance, float)
    return np.all(np.abs(wrapped_error(problem, x, goal)) <= tol, axis=-1)


def episode_setup(
    problem: Problem, episodes: int | None = None
) -> list[tuple[np.ndarray | None, np.ndarray | None, int]]:
    """Seeded (start state, goal values, reset seed) for each episode; the same for every mode."""
    ev = problem.evaluation
    rng = np.random.default_rng(ev.seed)
    out = []
    for _ in range(episodes or ev.episodes):
        x0 = rng.uniform(ev.start_low, ev.start_high) if ev.start_low is not None else None
        goal = rng.uniform(ev.goal_low, ev.goal_high) if ev.goal_low is not None else None
        out.append((x0, goal, int(rng.integers(2**31 - 1))))
    return out


def run_episode(
    problem: Problem, controller: Controller, index: int, x0: np.ndarray | None, goal: np.ndarray | None, seed: int
) -> Episode:
    """One closed-loop episode on a fresh plant."""
    env = make_plant(problem)
    try:
        obs, _ = env.reset(seed=seed, options={"state": x0} if x0 is not None else None)
        controller.reset(goal)
        x = plant_state(env, obs)
        X, U, ret, terminated = [x], [], 0.0, False
        for _ in range(problem.evaluation.steps):
            u = controller(x)
            obs, reward, terminated, truncated, _ = env.step(u)
            x = plant_state(env, obs)
            X.append(x)
            U.append(np.asarray(u, float))
            ret += float(reward)
            if terminated or truncated or controller.mpc.consecutive_failures >= problem.evaluation.max_failed_solves:
                break
    finally:
        env.close()
    X, U = np.array(X), np.array(U).reshape(-1, problem.nu)
    g = controller.goal
    failed = controller.mpc.consecutive_failures >= problem.evaluation.max_failed_solves
    sc = problem.evaluation.success
    if sc.kind == "terminated":
        success = bool(terminated) and not failed
        idx = list(problem.task.goal_indices) or list(range(problem.nx))
        final_error = float(np.max(np.maximum(g[idx] - X[-1, idx], 0.0)))
    else:
        checked = np.isfinite(np.array(sc.tolerance, float))
        e = wrapped_error(problem, X[-1], g)
        final_error = float(np.linalg.norm(e[checked]))
        if sc.kind == "final_state":
            success = bool(_within(problem, X[-1], g)) and not failed and not terminated
        else:
            hold = max(1, int(round(sc.hold_time / problem.env.dt)))
            success = len(X) > hold and not terminated and not failed and bool(np.all(_within(problem, X[-hold:], g)))
    spec = getattr(controller.mpc, "spec", None)  # the controller's own OCP cost (the same in every mode)
    objective = spec.objective if spec is not None else problem_cost(problem)
    cost = float(np.sum(objective.stage_batch(X[: len(U)], U, g))) if len(U) else 0.0
    return Episode(
        index,
        controller.mode,
        X[0],
        g,
        X,
        U,
        list(controller.records),
        bool(terminated),
        success,
        final_error,
        cost,
        ret,
        failed,
    )
