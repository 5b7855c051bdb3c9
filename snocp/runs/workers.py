"""Where episodes run: a pool of spawned processes, Ray, or this process (:class:`Workers`), and
:func:`evaluate`, every (mode, episode) job of a problem on them. Each job is seeded by its own
start, goal and reset seed, so the episodes do not depend on the worker count.

On Ray (``ray_address``: "local" starts a cluster in this process, "auto" joins the one ``ray
start`` started on this machine, else a head's ``HOST:PORT``) the workers are Ray actors of one
CPU each, restarted where one dies, and the job it ran runs again (``RAY_RETRIES``; Ray's own
multiprocessing pool would return the lost job as an error, and hands jobs out in turn, not to the
actor that is free)."""

from __future__ import annotations

import contextlib
import itertools
import pickle
import sys
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from snocp.plants.setup import defined_in_main
from snocp.problem import Problem
from snocp.problem import modes as mode_table
from snocp.runs.controller import controller_for
from snocp.runs.episode import Episode, episode_setup, run_episode
from snocp.util import interrupts
from snocp.util.errors import ConfigError
from snocp.util.progress import bar as progress_bar
from snocp.util.user_code import import_user_modules

_WORKER: dict = {}
RAY_RETRIES = 3  # a job whose worker died (its node lost, the OOM killer) runs again, this many times
RAY_MISSING = "--ray: Ray is not installed; pip install 'snocp[ray]' (or run on local processes: --workers)"


def ray_help(episodes: bool = True) -> str:
    """The ``--ray`` option's help: what runs on Ray, and the addresses."""
    jobs = "the episodes (--workers at a time), " if episodes else ""
    return (
        f"run the long jobs on Ray: {jobs}the model's fits, the aggregation rounds' episodes; ADDRESS "
        "'local' starts a cluster here, 'auto' joins the one 'ray start' started on this machine, else "
        "HOST:PORT of a cluster's head (needs the ray extra; docs/cluster.md)"
    )


def connect_ray(address: str):
    """The ``ray`` module, connected to the cluster at ``address`` (once per process: a later call
    reuses the connection). A ConfigError if Ray is not installed."""
    try:
        import ray  # deferred: ray
    except ImportError:
        raise ConfigError(RAY_MISSING) from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False if address == "local" else None)
    return ray


def cluster_cpus(address: str) -> int:
    """The CPUs of the Ray cluster at ``address``."""
    return max(1, int(connect_ray(address).cluster_resources().get("CPU", 1)))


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
    """Where the episodes run: ``workers`` spawned processes, ``workers`` Ray actors
    (``ray_address``: "local" or a cluster's address), or this process (``workers`` 1).

    Made before the artifacts are built (``snocp solve`` does on local processes), the processes
    start (imports, the problem) while this one still loads or trains; the artifacts travel with
    each job. A job runs as ``run(problem, controllers, job)``, ``controllers`` a dict the
    process keeps from job to job (its built controllers)."""

    def __init__(self, problem: Problem, modes: tuple[str, ...], workers: int = 1, ray_address: str | None = None):
        import multiprocessing as mp

        self.problem, self.pool, self.actors, self.controllers = problem, None, [], {}
        self.ray = ray_address is not None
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
            self.actors = _ray_actors(workers, args, ray_address)
        elif workers > 1:
            with _main_module_hidden():
                self.pool = mp.get_context("spawn").Pool(workers, _init_worker, args)
        elif args[-1]:
            _one_torch_thread()
        self.workers = workers

    @property
    def in_process(self) -> bool:
        """Whether the jobs run in this process."""
        return self.pool is None and not self.actors

    def imap(self, jobs: list[tuple], run=None):
        """The jobs' results (``run``: an episode of ``evaluate``'s jobs by default) as they finish.
        On spawned workers or Ray's, longest first: a mode whose episodes are the slowest (measured
        on its first ones) goes first, so the fast modes' episodes fill the end instead of one worker
        idling through the last slow episode; each job goes to the worker that is free."""
        run = run or run_job
        if self.actors:
            return self._on_ray(jobs, run)
        if self.pool is None:
            return (run(self.problem, self.controllers, j) for j in jobs)
        return self._longest_first(jobs, run)

    def _on_ray(self, jobs: list[tuple], run):
        """``_longest_first`` on Ray's actors (Ray's own pool hands the jobs out in turn, so that the
        jobs of one actor wait behind its slow one while another idles). No call is left running
        after the last job: an actor killed (``close``) during one would report it as failed."""
        import time

        import ray  # deferred: ray

        pending, cost, flight = list(jobs), {}, {}  # flight: a call -> (its actor, mode, start)

        def submit(actor) -> None:
            job = pending.pop(next_job(pending, cost))
            flight[actor.call.remote(_call, (run, job))] = (actor, job[0], time.monotonic())

        for actor in self.actors[: len(pending)]:
            submit(actor)
        while flight:
            (ref,), _ = ray.wait(list(flight), num_returns=1)
            actor, mode, t0 = flight.pop(ref)
            ep = _ray_result(ray, ref)
            cost.setdefault(mode, []).append(time.monotonic() - t0)
            if pending:
                submit(actor)
            yield ep

    def _longest_first(self, jobs: list[tuple], run):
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
                _call,
                ((run, job),),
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
        same time (local ones imported matplotlib while the last episodes ran; Ray's import it now)."""
        from snocp.runs import plots  # deferred: matplotlib

        if self.in_process or len(specs) < 2:
            return [plots.render(s) for s in specs]
        if self.actors:
            import ray  # deferred: ray

            calls = [a.call.remote(plots.render, s) for a, s in zip(itertools.cycle(self.actors), specs[1:])]
            first = plots.render(specs[0])
            return [first, *(_ray_result(ray, c) for c in calls)]
        rest = self.pool.map_async(plots.render, specs[1:])
        first = plots.render(specs[0])
        return [first, *rest.get()]

    def close(self, finished: bool = True) -> None:
        """The workers stopped. After every job has finished, local ones once idle (``Pool.close``
        and ``join``: terminating a pool whose task thread still hands out the idle workers' plot
        imports can leave that thread blocked on the queue's lock, and ``terminate`` waiting on it
        for ever); otherwise (an error, an interrupt) at once."""
        if self.actors:
            import ray  # deferred: ray

            for actor in self.actors:
                ray.kill(actor)
        elif self.pool is not None and finished:
            self.pool.close()
            self.pool.join()
        elif self.pool is not None:
            self.pool.terminate()
        self.pool, self.actors = None, []

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(finished=exc_type is None)


@contextlib.contextmanager
def started(problem: Problem, modes: tuple[str, ...], workers: int, ray_address: str | None, build: Callable):
    """A run's :class:`Workers` and its artifacts (``build()``). Local processes start while the
    artifacts load; Ray's actors once they are built, since each holds a CPU that the members' fits
    and the aggregation rounds' episodes (Ray tasks and actors of their own) need meanwhile."""
    if ray_address is None:
        with Workers(problem, modes, workers) as pool:
            yield pool, build()
    else:
        artifacts = build()
        with Workers(problem, modes, workers, ray_address) as pool:
            yield pool, artifacts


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
    rounds = problem.data.aggregation.controller if problem.data.aggregation is not None else None
    if rounds is not None and rounds.ocp is not None:  # the rounds' controller's own cost
        refs += (rounds.ocp.stage_cost, rounds.ocp.terminal_cost)
    plant = problem.plant.plant if problem.plant is not None else None
    if plant is not None and not problem.env.imports:  # a plant registered by the script itself
        refs += (plant.vector_field, plant.state_setter, plant.wrapper, plant.entry_point)
    return any(callable(r) and getattr(r, "__module__", "") == "__main__" for r in refs) or (
        problem.plant is not None and defined_in_main(problem.plant.plant.id)
    )


def _call(task: tuple):
    """A job on a worker process: ``run(problem, controllers, job)`` on the worker's problem."""
    run, job = task
    return run(_WORKER["problem"], _WORKER["controllers"], job)


class _RayWorker:
    """A Ray actor's body: the state of a spawned worker (``_init_worker``), then the calls."""

    def __init__(self, *args) -> None:
        _init_worker(*args)

    def call(self, fn: Callable, *args):
        return fn(*args)


def _ray_actors(workers: int, args: tuple, address: str) -> list:
    """``workers`` actors of one CPU each (so that a cluster spreads them over its nodes), each
    restarted where it dies, the call it was running run again on the new one."""
    ray = connect_ray(address)
    cpus = cluster_cpus(address)
    if workers > cpus:
        raise ConfigError(f"--workers: {workers} workers on Ray, whose cluster has {cpus} CPUs")
    actor = ray.remote(_RayWorker).options(num_cpus=1, max_restarts=RAY_RETRIES, max_task_retries=RAY_RETRIES)
    return [actor.remote(*args) for _ in range(workers)]


def _ray_result(ray, ref):
    """A Ray call's result; a job's own error raised as itself (Ray wraps it, its traceback chained)."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from exc
        raise


def run_job(problem: Problem, ctrls: dict, job: tuple) -> Episode:
    """One of ``evaluate``'s jobs (mode, index, start, goal, reset seed, artifacts): its episode, the
    mode's controller built once per export and process (kept in ``ctrls``)."""
    mode, index, x0, goal, seed, art = job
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
    art = artifacts if pool.in_process else artifacts.without_checkpoint()
    if pool.ray:  # a Ray worker's folder is not this process's
        art = replace(art, **{k: getattr(art, k).resolve() for k in ("data_path", "checkpoint_path", "export_dir")})
    jobs = [
        (m, i, x0, goal if goal is not None else g, seed, art) for i, (x0, g, seed) in enumerate(setup) for m in modes
    ]
    bar = progress_bar(total=len(jobs), desc="evaluate", unit="ep", enabled=progress)
    out: dict[str, list[Episode]] = {m: [] for m in modes}
    finished = False
    try:
        for ep in pool.imap(jobs):
            out[ep.mode].append(ep)
            bar.update(1)
            bar.set_postfix(mode=ep.mode, episode=ep.index, ok=int(ep.success))
        finished = True
    finally:
        if pool is not workers:
            pool.close(finished)
        bar.close()
    for eps in out.values():
        eps.sort(key=lambda e: e.index)
    return out
