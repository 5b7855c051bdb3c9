"""Where episodes run: a pool of spawned processes, Ray, or this process (:class:`Workers`), and
:func:`evaluate`, every (mode, episode) job of a problem on them. Each job is seeded by its own
start, goal and reset seed, so the episodes do not depend on the worker count."""

from __future__ import annotations

import contextlib
import pickle
import sys

import numpy as np

from snocp.plants.setup import defined_in_main
from snocp.problem import Problem
from snocp.problem import modes as mode_table
from snocp.runs.controller import controller_for
from snocp.runs.episode import Episode, episode_setup, run_episode
from snocp.util import interrupts
from snocp.util.progress import bar as progress_bar
from snocp.util.user_code import import_user_modules

_WORKER: dict = {}


def _needs_torch(modes: tuple[str, ...]) -> bool:
    return any(mode_table.get(m).needs_checkpoint for m in modes)


def _one_torch_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _init_worker(imports: tuple, base_dir: str, problem_blob: bytes, torch_needed: bool) -> None:
    """Worker start: import the problem's user modules first (they register the user's plant and
    hold the functions the pickled problem refers to), then unpickle the problem. torch (about a
    second per process) only where a mode runs the torch model."""
    interrupts.ignore_in_worker()
    if torch_needed:
        _one_torch_thread()
    import_user_modules(imports, base_dir)
    _WORKER.update(problem=pickle.loads(problem_blob), controllers={})


def _import_plots() -> None:
    from snocp.runs import plots  # noqa: F401  (matplotlib: half a second, better spent while a worker idles)


def next_job(pending: list[tuple], cost: dict[str, list[float]]) -> int:
    """Index of the job to start next (longest processing time first, learned online): a mode with
    no finished episode yet first (so that it is measured), else the mode whose finished episodes
    took longest on average; within a mode, the jobs in their order."""

    def key(k: int) -> tuple:
        seconds = cost.get(pending[k][0])
        return (seconds is None, sum(seconds) / len(seconds) if seconds else 0.0, -k)

    return max(range(len(pending)), key=key)


class Workers:
    """Where the episodes run: ``workers`` spawned processes, Ray's pool (``ray_address``: "local"
    or a cluster's address), or this process (``workers`` 1).

    Made before the artifacts are built (``snocp solve`` does), the processes start (imports,
    the problem) while this one still loads or trains; the artifacts travel with each job."""

    def __init__(self, problem: Problem, modes: tuple[str, ...], workers: int = 1, ray_address: str | None = None):
        import multiprocessing as mp

        self.problem, self.pool, self.ray = problem, None, ray_address is not None
        if workers > 1 and _defined_in_main(problem):
            # Functions defined in the user's script cannot be imported by another process.
            print(
                "evaluate: the problem uses functions or an env class defined in __main__; running in this "
                "process (put them in a module to use workers)",
                file=sys.stderr,
            )
            workers, ray_address, self.ray = 1, None, False
        args = (problem.env.imports, problem.base_dir, pickle.dumps(problem), _needs_torch(modes))
        if ray_address is not None:
            from ray.util.multiprocessing import Pool as RayPool

            self.pool = RayPool(
                workers, _init_worker, args, ray_address=None if ray_address == "local" else ray_address
            )
        elif workers > 1:
            with _main_module_hidden():
                self.pool = mp.get_context("spawn").Pool(workers, _init_worker, args)
        else:
            if args[-1]:
                _one_torch_thread()
            _WORKER.update(problem=problem, controllers={})
        self.workers = workers

    def imap(self, jobs: list[tuple]):
        """The jobs' episodes as they finish. On spawned workers, longest first: a mode whose
        episodes are the slowest (measured on its first ones) goes first, so the fast modes'
        episodes fill the end instead of one worker idling through the last slow episode."""
        if self.pool is None:
            return (_run_job(j) for j in jobs)
        if self.ray:
            return self.pool.imap(_run_job, jobs)
        return self._longest_first(jobs)

    def _longest_first(self, jobs: list[tuple]):
        import queue
        import time

        pending = list(jobs)
        done: queue.Queue = queue.Queue()
        cost: dict[str, list[float]] = {}  # mode -> wall seconds of its finished episodes
        in_flight = 0

        def submit() -> None:
            nonlocal in_flight
            job = pending.pop(next_job(pending, cost))
            t0 = time.monotonic()
            self.pool.apply_async(
                _run_job,
                (job,),
                callback=lambda ep, m=job[0]: done.put((ep, m, time.monotonic() - t0)),
                error_callback=lambda exc: done.put((exc, None, 0.0)),
            )
            in_flight += 1

        while pending and in_flight < self.workers:
            submit()
        while in_flight:
            ep, mode, seconds = done.get()
            in_flight -= 1
            if isinstance(ep, BaseException):
                raise ep
            cost.setdefault(mode, []).append(seconds)
            if pending:
                submit()
            else:  # a worker with nothing left to run: ready it to draw (``render``)
                self.pool.apply_async(_import_plots)
            yield ep

    def render(self, specs: list[tuple]) -> list[bytes]:
        """``snocp.runs.plots.render`` of every spec: the first here, the others on the workers at the
        same time (they imported matplotlib while the last episodes ran)."""
        from snocp.runs import plots  # deferred: matplotlib

        if self.pool is None or self.ray or len(specs) < 2:
            return [plots.render(s) for s in specs]
        rest = self.pool.map_async(plots.render, specs[1:])
        first = plots.render(specs[0])
        return [first, *rest.get()]

    def close(self) -> None:
        if self.pool is not None:
            self.pool.terminate()
            self.pool = None

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def _main_module_hidden():
    """Spawned workers re-run the parent's ``__main__`` (a user's script) unless it looks like an
    interactive interpreter; hide it while the pool starts, so a script needs no ``__main__`` guard.
    The workers import what they need themselves (``_init_worker``)."""
    main = sys.modules.get("__main__")
    saved = {k: getattr(main, k) for k in ("__file__", "__spec__") if main is not None and hasattr(main, k)}
    try:
        for k in saved:
            delattr(main, k) if k == "__file__" else setattr(main, k, None)
        yield
    finally:
        for k, v in saved.items():
            setattr(main, k, v)


def _defined_in_main(problem: Problem) -> bool:
    refs = (problem.ocp.stage_cost, problem.ocp.terminal_cost, problem.env.entry_point)
    plant = problem.plant.plant if problem.plant is not None else None
    if plant is not None and not problem.env.imports:  # a plant registered by the script itself
        refs += (plant.vector_field, plant.state_setter, plant.wrapper, plant.entry_point)
    return any(callable(r) and getattr(r, "__module__", "") == "__main__" for r in refs) or (
        problem.plant is not None and defined_in_main(problem.plant.plant.id)
    )


def _run_job(job: tuple) -> Episode:
    mode, index, x0, goal, seed, art = job
    problem, ctrls = _WORKER["problem"], _WORKER["controllers"]
    key = (mode, str(art.export_dir))
    if key not in ctrls:
        ctrls[key] = controller_for(problem, art, mode)
    return run_episode(problem, ctrls[key], index, x0, goal, seed)


def evaluate(
    problem: Problem,
    artifacts,
    modes: tuple[str, ...],
    episodes: int | None = None,
    goal: np.ndarray | None = None,
    workers: int | Workers = 1,
    progress: bool = True,
    ray_address: str | None = None,
) -> dict[str, list[Episode]]:
    """Every mode on the same seeded episodes; ``goal`` overrides the sampled goals.

    The (mode, episode) jobs run on ``workers`` processes (1 = in this process), or on a
    :class:`Workers` made beforehand. Each episode is seeded by its own start, goal and reset
    seed, so the results do not depend on the worker count; timings do if there are more workers
    than free cores. With ``ray_address`` ("local" for a local cluster, or a cluster's address)
    the same jobs run on Ray's Pool instead.
    """
    setup = episode_setup(problem, episodes)
    pool = workers if isinstance(workers, Workers) else Workers(problem, modes, workers, ray_address)
    # Another process gets the artifacts without the checkpoint (a mode that needs it, mppi, loads it from its file).
    art = artifacts if pool.pool is None else artifacts.without_checkpoint()
    jobs = [
        (m, i, x0, goal if goal is not None else g, seed, art) for i, (x0, g, seed) in enumerate(setup) for m in modes
    ]
    bar = progress_bar(total=len(jobs), desc="evaluate", unit="ep", enabled=progress)
    out: dict[str, list[Episode]] = {m: [] for m in modes}
    try:
        for ep in pool.imap(jobs):
            out[ep.mode].append(ep)
            bar.update(1)
            bar.set_postfix(mode=ep.mode, episode=ep.index, ok=int(ep.success))
    finally:
        if pool is not workers:
            pool.close()
        bar.close()
    for eps in out.values():
        eps.sort(key=lambda e: e.index)
    return out
