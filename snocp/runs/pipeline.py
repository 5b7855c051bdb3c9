"""``build``: collect -> train -> export -> [aggregate], each artifact cached by a hash of what
produced it (:mod:`snocp.runs.cache`), built under its lock; with ``data.aggregation`` the
artifacts returned are the last round's (its data, model and export), so every command uses the
aggregated model."""

from __future__ import annotations

from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path

from snocp.data import collect as data_mod
from snocp.data import dataset as dataset_mod
from snocp.data.dataset import Dataset
from snocp.data.logs import load_log
from snocp.problem import Problem, load_problem, modes
from snocp.runs.cache import Artifacts, checkpoint_ok, export, hashes, is_cached, log_line
from snocp.runs.controller import Controller, controller_for
from snocp.util.artifacts import LockChain, entry_lock

# Random-control trajectories shorter on average than this fraction of data.max_steps (a plant
# that terminates whatever the control, e.g. an unstable one) get a note suggesting data.aggregation.
SHORT_TRAJECTORIES = 0.25


def build(
    problem: Problem,
    results_dir: str | Path = "results",
    force: bool = False,
    progress: bool = True,
    ray_address: str | None = None,
) -> Artifacts:
    """Make sure data, checkpoint and exports exist for ``problem``; build what is missing, each
    entry under its lock (another run building it meanwhile: wait, then reuse it). With
    ``ray_address`` the model's fits and the aggregation rounds' episodes run on Ray (the
    same artifacts; the cache is the folder, which Ray's workers must see)."""
    h = hashes(problem)
    paths = _entries(results_dir, h)
    if (
        not force
        and problem.data.aggregation is None
        and paths.data.exists()
        and is_cached(problem, h, paths.ckpt, paths.export_dir)
    ):
        return Artifacts(paths.data, paths.ckpt, paths.export_dir, None, [])  # finished artifacts: read without locks
    with LockChain(progress) as locks:
        return _build(problem, results_dir, h, force, progress, locks, ray_address)


@dataclass(frozen=True)
class _Entries:
    """The cache folder and the entries in it of a problem's hashes: data, checkpoint, export."""

    cache: Path
    data: Path
    ckpt: Path
    export_dir: Path


def _entries(results_dir: str | Path, h: dict[str, str]) -> _Entries:
    """The cache entries of the hashes ``h`` under ``results_dir``."""
    cache = Path(results_dir) / "cache"
    return _Entries(
        cache, cache / f"data-{h['data']}.npz", cache / f"model-{h['model']}.pt", cache / f"export-{h['export']}"
    )


def _build(
    problem: Problem,
    results_dir: str | Path,
    h: dict[str, str],
    force: bool,
    progress: bool,
    locks: LockChain,
    ray_address: str | None = None,
) -> Artifacts:
    """``build`` with ``locks``: each entry is looked at only once its lock is held."""
    paths = _entries(results_dir, h)
    data_path, ckpt_path, export_dir = paths.data, paths.ckpt, paths.export_dir
    built: list[str] = []

    locks.take(data_path)
    dataset = None
    if force or not data_path.exists():
        dataset = _read_log(problem, progress) if problem.data.source is not None else _collect(problem, progress)
        dataset.meta["hash"] = h["data"]
        dataset_mod.save(dataset, data_path)
        built.append("data")

    locks.take(ckpt_path)  # (before the data's lock is released: see LockChain)
    if (
        not force
        and "data" not in built
        and is_cached(problem, h, ckpt_path, export_dir)
        and problem.data.aggregation is None
    ):
        return Artifacts(data_path, ckpt_path, export_dir, None, built)  # the checkpoint loads on first use
    checkpoint = _checkpoint(problem, h, dataset, paths, force, progress, built, ray_address)

    locks.take(export_dir)
    if export(checkpoint, export_dir, h["export"], problem.ocp.fd_method, force or "model" in built):
        built.append("export")
    artifacts = Artifacts(data_path, ckpt_path, export_dir, checkpoint, built)
    if problem.data.aggregation is not None:
        from snocp.runs.aggregate import aggregate  # deferred: torch (each round retrains)

        artifacts = aggregate(
            problem, artifacts, results_dir, force=force, progress=progress, locks=locks, ray_address=ray_address
        )
    return artifacts


def _read_log(problem: Problem, progress: bool) -> Dataset:
    """The dataset of ``data.source``, the user's log (its step must be env.dt)."""
    source = Path(problem.base_dir) / problem.data.source
    log_line(f"reading the logged trajectories of {source}", progress)
    dataset = load_log(
        source,
        dt=problem.env.dt,
        nx=problem.nx,
        nu=problem.nu,
        state_columns=problem.data.state_columns,
        control_columns=problem.data.control_columns,
    )
    if abs(dataset.meta["dt"] - problem.env.dt) > 1e-9 * problem.env.dt:
        raise ValueError(
            f"{source}: dt: the log's step is {dataset.meta['dt']:g}, the problem's env.dt is {problem.env.dt:g}"
        )
    return dataset


def _collect(problem: Problem, progress: bool) -> Dataset:
    """The random-control trajectories collected on the plant, and ``data.probes``' samples with them."""
    if problem.plant is None:
        raise ValueError(f"{problem.path}: data: no plant to collect from (give env.id or data.source)")
    log_line(f"collecting {problem.data.trajectories} random-control trajectories on {problem.env.id}", progress)
    dataset = data_mod.collect(
        problem.plant.make,
        problem.env.dt,
        problem.data.trajectories,
        problem.data.max_steps,
        problem.data.seed,
        problem.data.start_low,
        problem.data.start_high,
        progress,
        problem.data.hold_steps,
        problem.data.control_scales,
    )
    mean_length = dataset.meta["mean_length"]
    if mean_length < SHORT_TRAJECTORIES * problem.data.max_steps and problem.data.aggregation is None:
        log_line(
            f"note: the random-control trajectories end after {mean_length:.0f} steps on average (of "
            f"data.max_steps {problem.data.max_steps}): the data covers only where the plant goes before "
            "it terminates. data.aggregation adds the controller's own closed loops (docs/troubleshooting.md)",
            progress,
        )
    probes = problem.data.probes
    if probes is not None:
        log_line(f"probing {probes.samples} states of the box data.probes on {problem.env.id}", progress)
        extra = data_mod.probe(
            problem.plant.make,
            problem.env.dt,
            probes.samples,
            probes.state_low,
            probes.state_high,
            probes.seed,
            int(dataset.traj.max(initial=-1)) + 1,
            progress,
            probes.control_scale,
        )
        meta = {**dataset.meta, "probes": probes.samples, "samples": dataset.samples + extra.samples}
        dataset = dataset_mod.concat([dataset, extra])
        dataset.meta = meta
    return dataset


def _checkpoint(
    problem: Problem,
    h: dict[str, str],
    dataset: Dataset | None,
    paths: _Entries,
    force: bool,
    progress: bool,
    built: list,
    ray_address: str | None = None,
) -> dict:
    """The model's checkpoint: the cached one where it matches the problem, else trained on the data and saved."""
    from snocp.model import members as members_mod  # deferred: torch
    from snocp.model import train as train_mod  # deferred: torch

    data_path, ckpt_path = paths.data, paths.ckpt
    checkpoint = None
    if not force and ckpt_path.exists() and "data" not in built:
        checkpoint = train_mod.load_checkpoint(ckpt_path)
        if not checkpoint_ok(checkpoint, problem, h["model"]):
            log_line(f"{ckpt_path}: does not match the problem (hash or dimensions); retraining", progress)
            checkpoint = None
    if checkpoint is None:
        dataset = dataset or dataset_mod.load(data_path)
        if dataset.x.shape[1] != problem.nx or dataset.u.shape[1] != problem.nu:
            raise ValueError(
                f"{data_path}: dataset has N={dataset.x.shape[1]}, M={dataset.u.shape[1]} but the "
                f"problem has N={problem.nx}, M={problem.nu}"
            )
        if problem.train.members > 1:
            checkpoint = _fit_members(problem, dataset, paths.cache, force, progress, ray_address)
        else:
            where = ", as a Ray task" if ray_address else ""
            log_line(f"training the structured model on {dataset.samples} samples{where}", progress)
            checkpoint = members_mod.fit_one(dataset, problem.model, problem.train, progress, ray_address)
        checkpoint["hash"] = h["model"]
        checkpoint["data_hash"] = h["data"]
        train_mod.save_checkpoint(checkpoint, ckpt_path)
        built.append("model")
        log_line(f"train loss {checkpoint['train_loss']:.4g}, validation loss {checkpoint['val_loss']:.4g}", progress)
    return checkpoint


def _fit_members(
    problem: Problem, dataset, cache: Path, force: bool, progress: bool, ray_address: str | None = None
) -> dict:
    """``train.members``: each member is cached as the one model of its seed would be (a problem
    with ``train.seed + k`` reuses it, and an interrupted run keeps the finished members); the
    missing ones are fitted (side by side with ``train.processes``, or as Ray tasks with
    ``ray_address``), then averaged (snocp.model.members).
    Every member's entry is locked (in the order of k, so of the seed) while they are fitted."""
    from snocp.model import members as members_mod  # deferred: torch
    from snocp.model import train as train_mod  # deferred: torch

    K, fits, missing = problem.train.members, {}, []
    with ExitStack() as held:
        for k in range(K):
            member = replace(problem, train=members_mod.member_train(problem.train, k))
            hk = hashes(member)
            path = cache / f"model-{hk['model']}.pt"
            held.enter_context(entry_lock(path, progress))
            ckpt = train_mod.load_checkpoint(path) if not force and path.exists() else None
            if ckpt is not None and checkpoint_ok(ckpt, member, hk["model"]):
                fits[k] = ckpt
            else:
                missing.append((k, hk, path))
        side = f", {problem.train.processes} at a time" if len(missing) > 1 else ""
        log_line(
            f"training {len(missing)} of {K} members (train.members; {K - len(missing)} cached) on "
            f"{dataset.samples} samples" + (", as Ray tasks" if ray_address else side),
            progress,
        )
        where = {k: (hk, path) for k, hk, path in missing}

        def save(k: int, ckpt: dict) -> None:  # as each member is done: an interruption keeps it
            hk, path = where[k]
            ckpt.update(hash=hk["model"], data_hash=hk["data"])
            train_mod.save_checkpoint(ckpt, path)
            fits[k] = ckpt
            log_line(
                f"member {k + 1}/{K} (train.seed {problem.train.seed + k}): validation loss {ckpt['val_loss']:.4g}",
                progress,
            )

        members_mod.fit_members(
            dataset, problem.model, problem.train, list(where), progress, on_fit=save, ray_address=ray_address
        )
    mean = members_mod.average([fits[k] for k in range(K)], dataset, problem.train)
    # The mean's validation loss is measured where no member trained: with K members that is about
    # val_fraction^K of the data (at 0.2 and K = 4, one trajectory), so say how many samples it saw
    log_line(
        f"the members' mean: validation loss {mean['val_loss']:.4g} on the {mean['val_samples']} samples in "
        f"every member's validation split (the members' own: "
        f"{', '.join(f'{v:.4g}' for v in mean['member_val_losses'])})",
        progress,
    )
    return mean


def load_controller(
    problem: str | Path | Problem,
    mode: str = "structured",
    results_dir: str | Path = "results",
    force: bool = False,
    progress: bool = True,
) -> Controller:
    """Load a problem (file or object), build missing artifacts as ``snocp solve`` does (for a
    problem with ``data.source``, from the log alone: no plant needed), return a Controller."""
    modes.get(mode)  # an unknown mode fails before any work
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    artifacts = build(problem, results_dir, force=force, progress=progress)
    return controller_for(problem, artifacts, mode)
