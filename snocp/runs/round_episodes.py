"""The episodes of closed-loop data aggregation (snocp.runs.aggregate): the structured-mode MPC
on a round's model against the plant, from starts and goals of the task's distribution drawn from
the seed ``aggregation.seed + r`` (or, with ``closed_loop_starts``, a fraction of the starts
from the earlier rounds' closed loops), with Gaussian exploration noise on the applied control
(none in the last ``quiet_steps`` steps). Round r = 0 is the fixed set that ``select: monotone`` scores every
model on: seed ``aggregation.seed``, no noise at all.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np

from snocp.control.factory import make_mpc
from snocp.control.mpc import MPCController
from snocp.data.dataset import Dataset
from snocp.model import export as export_mod
from snocp.problem import AggregationConfig, Problem
from snocp.runs.controller import Controller
from snocp.runs.episode import Episode, episode_setup, run_episode
from snocp.runs.workers import Workers, cluster_cpus
from snocp.util.progress import bar as progress_bar

MODE = "structured"  # the controller whose closed loop is aggregated (the paper's method)


class NoisyController(Controller):
    """The MPC's control plus Gaussian exploration noise, clipped to the control box: the
    applied control (and so the recorded one) differs from the plan, so the data also shows
    the plant near, not only on, the controller's path. The first ``noisy_steps`` steps of an
    episode are noisy, the rest not (``quiet_steps``: the plant settles, so the episode's
    success means what the evaluation's does)."""

    def __init__(
        self, problem: Problem, mpc: MPCController, std: np.ndarray, rng: np.random.Generator, noisy_steps: int
    ) -> None:
        super().__init__(problem, mpc, MODE)
        self.std, self.rng, self.noisy_steps, self.k = std, rng, noisy_steps, 0
        self.low, self.high = np.array(problem.ocp.u_lower), np.array(problem.ocp.u_upper)

    def reset(self, goal: np.ndarray | None = None) -> None:
        super().reset(goal)
        self.k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        u = self.mpc(np.asarray(obs, dtype=float))
        noisy = self.k < self.noisy_steps
        if noisy:
            u = np.clip(u + self.rng.normal(0.0, self.std), self.low, self.high)
        u = u.astype(np.float32)
        if noisy and hasattr(self.mpc, "applied"):  # the offset-free estimate must not read the noise as a disturbance
            self.mpc.applied(u)
        self.k += 1
        return u


def aggregation(problem: Problem) -> AggregationConfig:
    """``data.aggregation`` of a problem that has one."""
    agg = problem.data.aggregation
    if agg is None:
        raise ValueError(f"{problem.name}: data.aggregation is not set")
    return agg


def rounds_problem(problem: Problem) -> Problem:
    """The problem with the controller the rounds run: the file's ``ocp`` and ``structured``
    sections, or those of ``data.aggregation.controller`` where it gives them."""
    c = aggregation(problem).controller
    if c is None:
        return problem
    return replace(problem, ocp=c.ocp or problem.ocp, structured=c.structured or problem.structured)


def episodes_problem(problem: Problem, r: int) -> Problem:
    """The problem whose seeded episodes are round r's: the aggregation's seed and step count, and
    the rounds' controller (:func:`rounds_problem`)."""
    agg = aggregation(problem)
    problem = rounds_problem(problem)
    return replace(
        problem, evaluation=replace(problem.evaluation, seed=agg.seed + r, steps=agg.steps or problem.evaluation.steps)
    )


def noise_std(problem: Problem, agg: AggregationConfig) -> np.ndarray:
    """Per control: ``noise`` times half the width of its box."""
    return agg.noise * 0.5 * (np.array(problem.ocp.u_upper) - np.array(problem.ocp.u_lower))


def closed_loop_episodes(
    problem: Problem,
    export_dir: Path,
    checkpoint: dict | None,
    r: int,
    progress: bool,
    ray_address: str | None = None,
    earlier: Dataset | None = None,
    shared: RoundWorkers | None = None,
) -> list[Episode]:
    """Round r's noisy structured-mode episodes on the plant (model of round r - 1): on
    ``aggregation.processes`` spawned processes (1: one after the other in this process), or with
    ``ray_address`` on Ray's pool, one actor per CPU of the cluster (at most one per episode
    wherever they run; the same episodes: each is seeded by its round and index).
    ``earlier``: the closed-loop samples of rounds 1..r - 1, where ``closed_loop_starts`` draws from.
    ``shared``: the aggregation's :class:`RoundWorkers`, whose processes run the jobs when it has any."""
    agg = aggregation(problem)
    ep_problem = episodes_problem(problem, r)
    setup = episode_setup(ep_problem, (agg.selection_episodes or agg.episodes) if r == 0 else agg.episodes)
    if r >= 2 and earlier is not None:  # closed_loop_starts: 0 (the default) keeps the box's
        setup = closed_loop_starts(problem, r, setup, earlier, checkpoint)
    workers = min(len(setup), agg.processes)
    if ray_address is not None:  # the export from the cluster's workers' folder, the weights from its file
        workers = min(len(setup), cluster_cpus(ray_address))
        checkpoint = None if (export_dir / export_mod.WEIGHTS_FILE).exists() else checkpoint
        export_dir = export_dir.resolve()
    jobs = [(MODE, i, x0, goal, seed, export_dir, checkpoint, r) for i, (x0, goal, seed) in enumerate(setup)]
    out: list[Episode] = []
    desc = (
        "score on the selection set"
        if r == 0
        else f"aggregate round {r}/{agg.rounds}"
        if r <= agg.rounds
        else f"measure round {r - 1}'s model"
    )
    bar = progress_bar(total=len(setup), desc=desc, unit="ep", enabled=progress)
    pool = shared.get() if shared is not None and ray_address is None and workers > 1 else None
    try:
        with Workers(ep_problem, (MODE,), workers, ray_address) if pool is None else nullcontext(pool) as run:
            for ep in run.imap(jobs, noisy_episode):
                out.append(ep)
                bar.update(1)
                bar.set_postfix(ok=sum(e.success for e in out))
    finally:
        bar.close()
    return sorted(out, key=lambda e: e.index)


class RoundWorkers:
    """The spawned processes (``aggregation.processes``) that run every batch of one aggregation's
    episodes: started at the first batch that runs, closed with the aggregation. A pool of its own
    per batch would pay each process's start (the imports of torch and the plant) again every
    round. Their problem is round 0's: a round's seed only draws the jobs' starts and goals, here."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self.pool: Workers | None = None

    def get(self) -> Workers:
        if self.pool is None:
            self.pool = Workers(episodes_problem(self.problem, 0), (MODE,), aggregation(self.problem).processes)
        return self.pool

    def __enter__(self) -> RoundWorkers:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self.pool is not None:
            self.pool.close(finished=exc_type is None)
            self.pool = None


def closed_loop_starts(
    problem: Problem, r: int, setup: list[tuple], earlier: Dataset, checkpoint: dict | None
) -> list[tuple]:
    """``setup`` with the first ``closed_loop_starts`` fraction of its episodes starting at states of
    ``earlier`` (the earlier rounds' closed loops) instead of the start box, goals and reset seeds
    kept; drawn without replacement from the seed ``(aggregation.seed + r, 0, 1)`` (a stream of its
    own: the noise's are ``(seed + r, i)``), uniformly or, with ``start_weights: disagreement``,
    with weights of the members' disagreement there (snocp.model.members.disagreement)."""
    agg = aggregation(problem)
    n = min(int(round(agg.closed_loop_starts * len(setup))), earlier.samples)
    if n == 0:
        return setup
    weights = np.ones(earlier.samples)
    if agg.start_weights == "disagreement":
        if checkpoint is None or not checkpoint.get("members"):
            raise ValueError(f"{problem.path}: data.aggregation.start_weights: disagreement needs the members' weights")
        from snocp.model import members  # deferred: torch

        weights = members.disagreement(checkpoint, earlier.x, earlier.u, earlier.xdot.std(axis=0))
        if not np.all(np.isfinite(weights)) or not weights.sum() > 0:  # members that agree everywhere
            weights = np.ones(earlier.samples)
    rng = np.random.default_rng((agg.seed + r, 0, 1))
    picked = rng.choice(earlier.samples, size=n, replace=False, p=weights / weights.sum())
    return [(earlier.x[j].copy(), goal, seed) for j, (_, goal, seed) in zip(picked, setup[:n])] + setup[n:]


def noisy_episode(problem: Problem, mpcs: dict, job: tuple) -> Episode:
    """One episode of a round (``job``: mode, index, start, goal, reset seed, export, checkpoint, round)
    on ``problem``, the round's (:func:`episodes_problem`); the MPC built once per export and process
    (kept in ``mpcs``), the exploration noise drawn from the round's seed and the episode's index."""
    mode, i, x0, goal, seed, export_dir, checkpoint, r = job
    key = ("aggregate", str(export_dir))
    if key not in mpcs:
        mpcs[key] = make_mpc(problem, export_dir, mode, checkpoint)
    agg = aggregation(problem)
    rng = np.random.default_rng((agg.seed + r, i))
    noisy_steps = 0 if r == 0 else problem.evaluation.steps - agg.quiet_steps  # round 0: the selection set
    ctrl = NoisyController(problem, mpcs[key], noise_std(problem, agg), rng, noisy_steps)
    return run_episode(problem, ctrl, i, x0, goal, seed)


def transitions(episodes: list[Episode], dt: float, first_traj: int) -> Dataset:
    """The episodes' (x, u, xdot) samples, as ``data.collect`` makes them, one trajectory each."""
    xs, us, xdots, trajs = [], [], [], []
    for k, e in enumerate(episodes):
        n = len(e.U)
        xs.append(e.X[:n])
        us.append(e.U)
        xdots.append((e.X[1 : n + 1] - e.X[:n]) / dt)
        trajs.append(np.full(n, first_traj + k))
    return Dataset(np.concatenate(xs), np.concatenate(us), np.concatenate(xdots), np.concatenate(trajs), {})


def figures(episodes: list[Episode]) -> dict:
    """The closed-loop figures of a batch of episodes that rounds and selections compare."""
    return {
        "episodes": len(episodes),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "terminated_episodes": int(sum(e.terminated for e in episodes)),
        "final_error_median": float(np.median([e.final_error for e in episodes])),
    }
