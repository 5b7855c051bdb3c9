"""The artifact cache: collect -> train -> export, each keyed by a hash of what produced it.

    <results>/cache/data-<h>.npz          h = hash(env, data)
    <results>/cache/model-<h>.pt          h = hash(env, data, model, train)
    <results>/cache/export-<h>/*.casadi   h = hash(the model's hash, ocp.fd_method)

Every artifact is written under a temporary name and renamed into place when complete, so an
interrupted run leaves nothing that a later run would take as finished. A cached artifact
whose recorded hash or dimensions do not match the problem is rebuilt, never used.
"""
from __future__ import annotations

import hashlib
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from snocp import data as data_mod
from snocp import export as export_mod
from snocp import train as train_mod
from snocp.artifacts import current_umask
from snocp.config import ConfigError, Problem, hashed_fields
from snocp.envs import make_env

FORMAT_VERSION = "1"


@dataclass
class Artifacts:
    data_path: Path
    checkpoint_path: Path
    export_dir: Path
    checkpoint: dict
    built: list[str]


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def hashes(problem: Problem) -> dict[str, str]:
    train = {k: v for k, v in hashed_fields(problem.train).items() if k != "threads"}  # threads: same result
    model = problem.section_hash("env", "data", "model", extra=FORMAT_VERSION + repr(sorted(train.items())))
    return {"data": problem.section_hash("env", "data", extra=FORMAT_VERSION), "model": model,
            "export": hashlib.sha256(f"{model} fd_method={problem.ocp.fd_method}".encode()).hexdigest()[:12]}


def _checkpoint_ok(ckpt: dict, problem: Problem, model_hash: str) -> bool:
    return (ckpt.get("hash") == model_hash and ckpt.get("nx") == problem.nx and ckpt.get("nu") == problem.nu)


def check_env_matches(problem: Problem) -> None:
    """The env exists with these kwargs and has N states and M controls, before any work."""
    try:
        env = make_env(problem.env.id, problem.env.dt, problem.env.kwargs)
    except TypeError as exc:
        raise ConfigError(f"{problem.path}: env.kwargs: {exc}") from None
    try:
        n_obs, n_act = env.observation_space.shape[0], env.action_space.shape[0]
    finally:
        env.close()
    if n_obs != problem.nx:
        raise ConfigError(f"{problem.path}: task.goal_state: expected {n_obs} entries (the env's state), got {problem.nx}")
    if n_act != problem.nu:
        raise ConfigError(f"{problem.path}: ocp.u_lower: expected {n_act} entries (the env's controls), got {problem.nu}")


def build(problem: Problem, results_dir: str | Path = "results", force: bool = False,
          progress: bool = True) -> Artifacts:
    """Make sure data, checkpoint and exports exist for ``problem``; build what is missing."""
    check_env_matches(problem)
    cache = Path(results_dir) / "cache"
    h = hashes(problem)
    data_path = cache / f"data-{h['data']}.npz"
    ckpt_path = cache / f"model-{h['model']}.pt"
    export_dir = cache / f"export-{h['export']}"
    built: list[str] = []

    dataset = None
    if force or not data_path.exists():
        _log(f"collecting {problem.data.trajectories} random-control trajectories on {problem.env.id}", progress)
        dataset = data_mod.collect(lambda: make_env(problem.env.id, problem.env.dt, problem.env.kwargs),
                                   problem.env.dt, problem.data.trajectories, problem.data.max_steps,
                                   problem.data.seed, problem.data.start_low, problem.data.start_high, progress,
                                   problem.data.hold_steps)
        dataset.meta["hash"] = h["data"]
        data_mod.save(dataset, data_path)
        built.append("data")

    checkpoint = None
    if not force and ckpt_path.exists() and "data" not in built:
        checkpoint = train_mod.load_checkpoint(ckpt_path)
        if not _checkpoint_ok(checkpoint, problem, h["model"]):
            _log(f"{ckpt_path}: does not match the problem (hash or dimensions); retraining", progress)
            checkpoint = None
    if checkpoint is None:
        dataset = dataset or data_mod.load(data_path)
        if dataset.x.shape[1] != problem.nx or dataset.u.shape[1] != problem.nu:
            raise ValueError(f"{data_path}: dataset has N={dataset.x.shape[1]}, M={dataset.u.shape[1]} but the "
                             f"problem has N={problem.nx}, M={problem.nu}")
        _log(f"training the structured model on {dataset.samples} samples", progress)
        checkpoint = train_mod.fit(dataset, problem.model, problem.train, progress)
        checkpoint["hash"] = h["model"]
        checkpoint["data_hash"] = h["data"]
        train_mod.save_checkpoint(checkpoint, ckpt_path)
        built.append("model")
        _log(f"train loss {checkpoint['train_loss']:.4g}, validation loss {checkpoint['val_loss']:.4g}", progress)

    marker = export_dir / "COMPLETE"
    if force or "model" in built or not marker.exists() or marker.read_text().strip() != h["export"]:
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{export_dir.name}.", dir=cache))   # private to this run
        tmp_dir.chmod(0o777 & ~current_umask())      # mkdtemp makes it 0700; the export is not private
        export_mod.export_all(export_mod.weights_from_checkpoint(checkpoint), tmp_dir, problem.ocp.fd_method)
        (tmp_dir / "COMPLETE").write_text(h["export"] + "\n")
        shutil.rmtree(export_dir, ignore_errors=True)
        try:
            tmp_dir.rename(export_dir)
        except OSError:                      # another run committed the same export meanwhile
            shutil.rmtree(tmp_dir, ignore_errors=True)
        built.append("export")
    return Artifacts(data_path, ckpt_path, export_dir, checkpoint, built)
