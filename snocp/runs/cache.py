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
from dataclasses import dataclass, field, replace
from pathlib import Path

from snocp.model import export as export_mod
from snocp.problem import Problem, hashed_fields
from snocp.util.artifacts import current_umask, write_json

FORMAT_VERSION = "1"
MODEL_INFO_FILE = "model.json"  # in an export: the checkpoint's samples, losses, hashes and device
# "device": where the model was trained (train.device resolved: "cpu", "cuda:0"; null for a
# checkpoint older than the field), a record in no hash
_MODEL_INFO = ("samples", "train_loss", "val_loss", "hash", "data_hash", "nx", "nu", "device")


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
            from snocp.model.train import load_checkpoint  # deferred: torch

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
        """The checkpoint's samples, train and validation loss, hashes and device, from the export."""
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


def log_line(msg: str, progress: bool) -> None:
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
    """Whether the export's record of its checkpoint matches the problem (as ``checkpoint_ok``, without torch)."""
    try:
        return checkpoint_ok(json.loads((export_dir / MODEL_INFO_FILE).read_text()), problem, model_hash)
    except (OSError, ValueError):
        return False


def checkpoint_ok(ckpt: dict, problem: Problem, model_hash: str) -> bool:
    return ckpt.get("hash") == model_hash and ckpt.get("nx") == problem.nx and ckpt.get("nu") == problem.nu


def is_cached(problem: Problem, h: dict[str, str], ckpt_path: Path, export_dir: Path) -> bool:
    """Whether the checkpoint and a complete export of it that matches the problem are there."""
    return ckpt_path.exists() and export_complete(export_dir, h["export"]) and _info_ok(export_dir, problem, h["model"])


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
