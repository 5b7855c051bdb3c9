"""The artifact cache: collect -> train -> export, each keyed by a hash of what produced it.

    <results>/cache/data-<h>.npz          h = hash(env, data) (with data.source: and the log file's content)
    <results>/cache/model-<h>.pt          h = hash(env, data, model, train)
    <results>/cache/export-<h>/*.casadi   h = hash(the model's hash, ocp.fd_method)
    <results>/cache/round-<h>.npz, .pt    with data.aggregation: each closed-loop round (snocp.runs.aggregate)

collect -> train -> export -> [aggregate]: with ``data.aggregation`` the artifacts returned are
the last round's (its data, model and export), so every command uses the aggregated model.

Every artifact is written under a temporary name and renamed into place when complete, so an
interrupted run leaves nothing that a later run would take as finished. A cached artifact
whose recorded hash or dimensions do not match the problem is rebuilt, never used.

Every entry is built under its lock (``<entry>.lock``, snocp.util.artifacts.LockChain), taken hand
over hand in the order above: runs of the same problem started at once on one results folder
build each artifact once, the others wait for it and reuse it. A run that finds everything
cached takes no lock.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path

from snocp.model import export as export_mod
from snocp.problem import Problem, hashed_fields
from snocp.util.artifacts import LockChain, current_umask, entry_lock, write_json

FORMAT_VERSION = "1"
MODEL_INFO_FILE = "model.json"  # in an export: the checkpoint's samples, losses and hashes
_MODEL_INFO = ("samples", "train_loss", "val_loss", "hash", "data_hash", "nx", "nu")


@dataclass
class Artifacts:
    """What ``build`` made or found. The torch checkpoint is loaded on first use of ``checkpoint``:
    a cached run whose modes need only the export (every mode but mppi) never imports torch."""

    data_path: Path
    checkpoint_path: Path
    export_dir: Path
    loaded_checkpoint: dict | None
    built: list[str]
    rounds: list[dict] = field(default_factory=list)  # data.aggregation: one entry per round (snocp.runs.aggregate)
    selection: dict | None = None  # data.aggregation.select best: which model, and why

    @property
    def checkpoint(self) -> dict:
        if self.loaded_checkpoint is None:
            from snocp.model.train import load_checkpoint

            ckpt = load_checkpoint(self.checkpoint_path)
            expected = self.model_info.get("hash")
            if ckpt.get("hash") != expected:
                raise ValueError(
                    f"{self.checkpoint_path}: records model {ckpt.get('hash')}, but its export "
                    f"{self.export_dir.name} was made from {expected}: rerun with --force"
                )
            self.loaded_checkpoint = ckpt
        return self.loaded_checkpoint

    @property
    def weights(self) -> export_mod.NetWeights:
        """The network as plain arrays, from the export (no torch)."""
        return export_mod.weights_of(self.export_dir) or export_mod.weights_from_checkpoint(self.checkpoint)

    @property
    def model_info(self) -> dict:
        """The checkpoint's samples, train and validation loss, and hashes, from the export."""
        path = self.export_dir / MODEL_INFO_FILE
        if path.exists():
            return json.loads(path.read_text())
        return _model_info(self.checkpoint)

    def cache_summary(self) -> dict:
        """What this command reused from the cache and what it built (``runs.cache_line`` prints it)."""
        return {"reused": [k for k in ("data", "model", "export") if k not in self.built], "built": list(self.built)}

    def without_checkpoint(self) -> Artifacts:
        """A copy that does not carry the loaded checkpoint (what worker processes get)."""
        return replace(self, loaded_checkpoint=None)


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def _content_hash(problem: Problem) -> str:
    """The bytes of what the problem reads from files: a data log, and user modules imported by path."""
    files = [p for p in problem.env.imports if p.endswith(".py")] + (
        [problem.data.source] if problem.data.source else []
    )
    h = hashlib.sha256()
    for f in files:
        h.update((Path(problem.base_dir) / f).read_bytes())
    return h.hexdigest()[:12] if files else ""


def hashes(problem: Problem) -> dict[str, str]:
    # train.threads: more than one thread changes the rounding of torch's float reductions (a float32
    # fit differs after 2 epochs), so a count other than the default 1 is in the hash (1 is not:
    # the caches made before stay valid)
    # (train.processes: each member's fit is the same in a process of its own)
    train = {k: v for k, v in hashed_fields(problem.train).items() if k != "processes" and (k != "threads" or v != 1)}
    files = _content_hash(problem)
    # model.normalize's least-squares start is bitwise reproducible since 0.10 (gelsd, snocp.model.net):
    # the models of the earlier code get another hash, so that a cache holds only reproducible ones
    fit_code = " lstsq=gelsd" if problem.model.normalize else ""
    model = problem.section_hash(
        "env", "data", "model", extra=FORMAT_VERSION + files + repr(sorted(train.items())) + fit_code
    )
    return {
        "data": problem.section_hash("env", "data", extra=FORMAT_VERSION + files),
        "model": model,
        "export": hashlib.sha256(f"{model} fd_method={problem.ocp.fd_method}".encode()).hexdigest()[:12],
    }


def _info_ok(export_dir: Path, problem: Problem, model_hash: str) -> bool:
    """Whether the export's record of its checkpoint matches the problem (as ``_checkpoint_ok``, without torch)."""
    try:
        return _checkpoint_ok(json.loads((export_dir / MODEL_INFO_FILE).read_text()), problem, model_hash)
    except (OSError, ValueError):
        return False


def _checkpoint_ok(ckpt: dict, problem: Problem, model_hash: str) -> bool:
    return ckpt.get("hash") == model_hash and ckpt.get("nx") == problem.nx and ckpt.get("nu") == problem.nu


def _cached(problem: Problem, h: dict[str, str], ckpt_path: Path, export_dir: Path) -> bool:
    """Whether the checkpoint and a complete export of it that matches the problem are there."""
    return ckpt_path.exists() and export_complete(export_dir, h["export"]) and _info_ok(export_dir, problem, h["model"])


def build(
    problem: Problem, results_dir: str | Path = "results", force: bool = False, progress: bool = True
) -> Artifacts:
    """Make sure data, checkpoint and exports exist for ``problem``; build what is missing, each
    entry under its lock (another run building it meanwhile: wait, then reuse it)."""
    cache = Path(results_dir) / "cache"
    h = hashes(problem)
    data_path = cache / f"data-{h['data']}.npz"
    ckpt_path = cache / f"model-{h['model']}.pt"
    export_dir = cache / f"export-{h['export']}"
    if (
        not force
        and problem.data.aggregation is None
        and data_path.exists()
        and _cached(problem, h, ckpt_path, export_dir)
    ):
        return Artifacts(data_path, ckpt_path, export_dir, None, [])  # finished artifacts: read without locks
    with LockChain(progress) as locks:
        return _build(problem, results_dir, h, force, progress, locks)


def _build(
    problem: Problem, results_dir: str | Path, h: dict[str, str], force: bool, progress: bool, locks: LockChain
) -> Artifacts:
    """``build`` with ``locks``: each entry is looked at only once its lock is held."""
    cache = Path(results_dir) / "cache"
    data_path = cache / f"data-{h['data']}.npz"
    ckpt_path = cache / f"model-{h['model']}.pt"
    export_dir = cache / f"export-{h['export']}"
    built: list[str] = []

    locks.take(data_path)
    dataset = None
    if force or not data_path.exists():
        from snocp.data import collect as data_mod

        if problem.data.source is not None:
            from snocp.data.logs import load_log

            source = Path(problem.base_dir) / problem.data.source
            _log(f"reading the logged trajectories of {source}", progress)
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
                    f"{source}: dt: the log's step is {dataset.meta['dt']:g}, the problem's "
                    f"env.dt is {problem.env.dt:g}"
                )
        else:
            if problem.plant is None:
                raise ValueError(f"{problem.path}: data: no plant to collect from (give env.id or data.source)")
            _log(f"collecting {problem.data.trajectories} random-control trajectories on {problem.env.id}", progress)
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
            probes = problem.data.probes
            if probes is not None:
                _log(f"probing {probes.samples} states of the box data.probes on {problem.env.id}", progress)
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
                dataset = data_mod.concat([dataset, extra])
                dataset.meta = meta
        dataset.meta["hash"] = h["data"]
        data_mod.save(dataset, data_path)
        built.append("data")

    locks.take(ckpt_path)  # (before the data's lock is released: see LockChain)
    if (
        not force
        and "data" not in built
        and _cached(problem, h, ckpt_path, export_dir)
        and problem.data.aggregation is None
    ):
        return Artifacts(data_path, ckpt_path, export_dir, None, built)  # the checkpoint loads on first use
    from snocp.data import collect as data_mod
    from snocp.model import train as train_mod

    checkpoint = None
    if not force and ckpt_path.exists() and "data" not in built:
        checkpoint = train_mod.load_checkpoint(ckpt_path)
        if not _checkpoint_ok(checkpoint, problem, h["model"]):
            _log(f"{ckpt_path}: does not match the problem (hash or dimensions); retraining", progress)
            checkpoint = None
    if checkpoint is None:
        dataset = dataset or data_mod.load(data_path)
        if dataset.x.shape[1] != problem.nx or dataset.u.shape[1] != problem.nu:
            raise ValueError(
                f"{data_path}: dataset has N={dataset.x.shape[1]}, M={dataset.u.shape[1]} but the "
                f"problem has N={problem.nx}, M={problem.nu}"
            )
        if problem.train.members > 1:
            checkpoint = _fit_members(problem, dataset, cache, force, progress)
        else:
            _log(f"training the structured model on {dataset.samples} samples", progress)
            checkpoint = train_mod.fit(dataset, problem.model, problem.train, progress)
        checkpoint["hash"] = h["model"]
        checkpoint["data_hash"] = h["data"]
        train_mod.save_checkpoint(checkpoint, ckpt_path)
        built.append("model")
        _log(f"train loss {checkpoint['train_loss']:.4g}, validation loss {checkpoint['val_loss']:.4g}", progress)

    locks.take(export_dir)
    if export(checkpoint, export_dir, h["export"], problem.ocp.fd_method, force or "model" in built):
        built.append("export")
    artifacts = Artifacts(data_path, ckpt_path, export_dir, checkpoint, built)
    if problem.data.aggregation is not None:
        from snocp.runs.aggregate import aggregate

        artifacts = aggregate(problem, artifacts, results_dir, force=force, progress=progress, locks=locks)
    return artifacts


def _fit_members(problem: Problem, dataset, cache: Path, force: bool, progress: bool) -> dict:
    """``train.members``: each member is cached as the one model of its seed would be (a problem
    with ``train.seed + k`` reuses it, and an interrupted run keeps the finished members); the
    missing ones are fitted (side by side with ``train.processes``), then averaged (snocp.model.members).
    Every member's entry is locked (in the order of k, so of the seed) while they are fitted."""
    from snocp.model import members as members_mod
    from snocp.model import train as train_mod

    K, fits, missing = problem.train.members, {}, []
    with ExitStack() as held:
        for k in range(K):
            member = replace(problem, train=members_mod.member_train(problem.train, k))
            hk = hashes(member)
            path = cache / f"model-{hk['model']}.pt"
            held.enter_context(entry_lock(path, progress))
            ckpt = train_mod.load_checkpoint(path) if not force and path.exists() else None
            if ckpt is not None and _checkpoint_ok(ckpt, member, hk["model"]):
                fits[k] = ckpt
            else:
                missing.append((k, hk, path))
        _log(
            f"training {len(missing)} of {K} members (train.members; {K - len(missing)} cached) on "
            f"{dataset.samples} samples" + (f", {problem.train.processes} at a time" if len(missing) > 1 else ""),
            progress,
        )
        where = {k: (hk, path) for k, hk, path in missing}

        def save(k: int, ckpt: dict) -> None:  # as each member is done: an interruption keeps it
            hk, path = where[k]
            ckpt.update(hash=hk["model"], data_hash=hk["data"])
            train_mod.save_checkpoint(ckpt, path)
            fits[k] = ckpt
            _log(
                f"member {k + 1}/{K} (train.seed {problem.train.seed + k}): validation loss {ckpt['val_loss']:.4g}",
                progress,
            )

        members_mod.fit_members(dataset, problem.model, problem.train, list(where), progress, on_fit=save)
    mean = members_mod.average([fits[k] for k in range(K)], dataset, problem.train)
    # The mean's validation loss is measured where no member trained: with K members that is about
    # val_fraction^K of the data (at 0.2 and K = 4, one trajectory), so say how many samples it saw
    _log(
        f"the members' mean: validation loss {mean['val_loss']:.4g} on the {mean['val_samples']} samples in "
        f"every member's validation split (the members' own: "
        f"{', '.join(f'{v:.4g}' for v in mean['member_val_losses'])})",
        progress,
    )
    return mean


def export_complete(export_dir: Path, export_hash: str) -> bool:
    """Whether ``export_dir`` holds a finished export of this hash, with its torch-free weights and model info."""
    marker = export_dir / "COMPLETE"
    return (
        marker.exists()
        and marker.read_text().strip() == export_hash
        and (export_dir / export_mod.WEIGHTS_FILE).exists()
        and (export_dir / MODEL_INFO_FILE).exists()
    )


def _write_model_files(checkpoint: dict, directory: Path) -> None:
    export_mod.save_weights(export_mod.weights_from_checkpoint(checkpoint), directory / export_mod.WEIGHTS_FILE)
    write_json(directory / MODEL_INFO_FILE, _model_info(checkpoint))


def _model_info(checkpoint: dict) -> dict:
    return {k: checkpoint.get(k) for k in _MODEL_INFO}


def export(checkpoint: dict, export_dir: Path, export_hash: str, fd_method: str, force: bool = False) -> bool:
    """Write the checkpoint's CasADi functions, its weights as arrays and its model info to
    ``export_dir`` unless a complete export with this hash is there; True if written. Built in a
    private temporary directory and renamed."""
    marker = export_dir / "COMPLETE"
    if not force and marker.exists() and marker.read_text().strip() == export_hash:
        info = export_dir / MODEL_INFO_FILE
        if (
            not export_complete(export_dir, export_hash)  # an export of snocp <= 0.4: add the files
            or json.loads(info.read_text()) != _model_info(checkpoint)
        ):
            _write_model_files(checkpoint, export_dir)
        return False
    cache = export_dir.parent
    cache.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{export_dir.name}.", dir=cache))  # private to this run
    tmp_dir.chmod(0o777 & ~current_umask())  # mkdtemp makes it 0700; the export is not private
    export_mod.export_all(export_mod.weights_from_checkpoint(checkpoint), tmp_dir, fd_method)
    _write_model_files(checkpoint, tmp_dir)
    (tmp_dir / "COMPLETE").write_text(export_hash + "\n")
    shutil.rmtree(export_dir, ignore_errors=True)
    try:
        tmp_dir.rename(export_dir)
    except OSError:  # another run committed the same export meanwhile
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return True
