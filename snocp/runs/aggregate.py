"""Closed-loop data aggregation (DAgger / PETS / MBPO style): the controller's own episodes
become training data, so the model learns where the closed loop goes, not only where random
controls went.

After the random-control data and the first model (``snocp.runs.pipeline.build``), round r = 1..R of
``data.aggregation``:

1. runs the structured-mode MPC on the model selected after round r - 1 against the plant, from
   starts and goals of the task's distribution (``evaluation.start_*``, ``goal_*``) drawn from the seed
   ``aggregation.seed + r`` (never ``evaluation.seed``: the evaluation episodes stay unseen;
   with ``closed_loop_starts``, a fraction of the starts are states of the earlier rounds' closed
   loops, drawn uniformly or where the members disagree most),
   with Gaussian exploration noise on the applied control (none in the last ``quiet_steps``
   steps, so that the episode settles and its success is judged as the evaluation's);
2. measures that model's loss on those new transitions before training on them
   (the prediction error where the closed loop took the plant), its open-loop prediction error
   over the OCP's horizon along them (``horizon_error``: what the MPC plans with) and the
   episodes' success;
3. adds the transitions to the data (random data + rounds 1..r), retrains from that model's
   weights for ``aggregation.epochs`` epochs (at ``aggregation.lr``), and exports.

Which model the next round collects with and the problem then uses is ``select``
(:mod:`snocp.runs.selection`): with ``monotone`` (the default) every model is scored on one
fixed, noise-free set of episodes (seed ``aggregation.seed``) and a round's model replaces the
incumbent only if it does at least as well there, and the next round collects with the
incumbent and retrains from its weights; with ``last`` the rounds chain through every model and
the problem uses the last one; with ``best``, the model (the first one's or a round's) whose
closed loop did best: the success of the episodes it drove (round r + 1's for the model of
round r; for the last round's model, one more batch of episodes, seed
``aggregation.seed + rounds + 1``, run only to measure it), ties broken by the lower final-error
median, then by the later model. A round's retraining can make the closed loop worse while the
validation loss barely moves (docs/studies/aggregation-selection.md), so the closed loop is the
measure, as the validation loss is for the epochs of one training.

Each round is cached under its own hash, a chain: h_r = hash(h_{r-1}, r, the aggregation
settings but ``rounds``, and the sections the closed loop depends on), h_0 = the first model's.
Raising ``rounds`` reuses the finished rounds; an interrupted round leaves nothing (every file
is written under a temporary name and renamed); each is built under its lock, one chain with
the first model's (snocp.util.artifacts.LockChain), so runs at once build a round once:

    <results>/cache/round-<h>.npz     the round's transitions; its metrics in the meta
    <results>/cache/round-<h>.pt      the model trained on random data + rounds 1..r
    <results>/cache/export-<h'>/      its CasADi functions (h' = hash(h, ocp.fd_method))
    <results>/cache/select-<h''>.json  (monotone) its figures on the selection set

The measurement of the last model is round R + 1's transitions (``round-<h_{R+1}>.npz``), so
raising ``rounds`` later reuses them.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from snocp.data import dataset as dataset_mod
from snocp.data.dataset import Dataset, concat
from snocp.model import losses
from snocp.model import members as members_mod
from snocp.model import train as train_mod
from snocp.problem import Problem
from snocp.problem.hashing import _jsonable
from snocp.runs.cache import Artifacts, export
from snocp.runs.episode import wrapped_error
from snocp.runs.round_episodes import (  # noqa: F401 (closed_loop_episodes, NoisyController: this module's API too)
    MODE,
    NoisyController,
    RoundWorkers,
    closed_loop_episodes,
    episodes_problem,
    figures,
    rounds_problem,
    transitions,
)
from snocp.runs.selection import Monotone, score, select
from snocp.util.artifacts import LockChain


@dataclass
class Round:
    """One finished round: where its files are, and its figures (an entry of metrics.json)."""

    hash: str
    data_path: Path
    checkpoint_path: Path
    export_dir: Path
    checkpoint: dict
    metrics: dict


def loop_blob(problem: Problem) -> str:
    """What a round's closed loop depends on besides the model: the aggregation settings but
    ``rounds`` (and ``select``, unless ``monotone``, whose rounds collect with the selected model),
    the episodes' distribution and the sections of the controller the rounds run (the file's, or
    ``data.aggregation.controller``'s: rounds that ran the same controller share their hash)."""
    agg = problem.data.aggregation
    ev = problem.evaluation
    skip = ("rounds", "processes") if agg.select == "monotone" else ("rounds", "select", "processes")
    loop = {
        "aggregation": {k: v for k, v in _jsonable(agg).items() if k not in skip},
        "steps": agg.steps or ev.steps,
        "episodes_from": _jsonable(
            {
                k: getattr(ev, k)
                for k in ("start_low", "start_high", "goal_low", "goal_high", "success", "max_failed_solves")
            }
        ),
        "controller": rounds_problem(problem).section_hash("ocp", "structured", "task"),
    }
    return json.dumps(loop, sort_keys=True)


def round_hashes(problem: Problem, model_hash: str, rounds: int | None = None) -> list[str]:
    """h_1..h_R: each round's hash chained on the previous one (h_0 = the first model's);
    ``rounds`` overrides ``aggregation.rounds``."""
    blob = loop_blob(problem)
    out, h = [], model_hash
    for r in range(1, (rounds or problem.data.aggregation.rounds) + 1):
        h = hashlib.sha256(f"round {r} after {h}: {blob}".encode()).hexdigest()[:12]
        out.append(h)
    return out


def export_hash(round_hash: str, fd_method: str) -> str:
    return hashlib.sha256(f"{round_hash} fd_method={fd_method}".encode()).hexdigest()[:12]


def horizon_error(problem: Problem, checkpoint: dict, data: Dataset) -> tuple[float, float]:
    """The model's open-loop prediction over the rounds' OCP's horizon along recorded transitions: from
    every state with ``ocp.horizon`` recorded steps after it, that many Euler steps of the model
    under the recorded controls, and the norm of the (angle-wrapped) error to the recorded state
    at the end, over the entries the success tolerance checks (all with ``kind: terminated``), in
    the units of ``final_error``. Median and 90th percentile over the starts (nan if none). The
    one-step loss does not show a drift that builds up along the plan; this does (docs/high-dimensional.md)."""
    import torch

    H, dt = rounds_problem(problem).ocp.horizon, problem.env.dt
    starts, windows = losses.window_index(losses.successors(data, dt), np.arange(data.samples), H)
    if not len(starts):
        return float("nan"), float("nan")
    model = train_mod.build_model(checkpoint)
    x = torch.from_numpy(np.ascontiguousarray(data.x[starts])).double()
    with torch.no_grad():
        for k in range(H):
            x = x + dt * model(x, torch.from_numpy(np.ascontiguousarray(data.u[windows[:, k]])).double())
    end = windows[:, -1]
    e = wrapped_error(problem, x.numpy(), data.x[end] + dt * data.xdot[end])
    sc = problem.evaluation.success
    checked = np.isfinite(np.array(sc.tolerance, float)) if sc.kind != "terminated" else np.ones(problem.nx, bool)
    err = np.linalg.norm(e[:, checked], axis=1)
    return float(np.median(err)), float(np.percentile(err, 90))


def _with_loss_weight(checkpoint: dict, dataset: Dataset, problem: Problem) -> dict:
    """A checkpoint from before ``loss_weight`` was stored: the weight recomputed from its data."""
    if "loss_weight" in checkpoint:
        return checkpoint
    tr, _ = train_mod.split(dataset, problem.train.val_fraction, problem.train.seed)
    w = losses.loss_weight(dataset, tr, problem.train)
    return {**checkpoint, "loss_weight": None if w is None else w.tolist()}


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def collect_round(
    problem: Problem,
    r: int,
    h: str,
    prev: Artifacts,
    data_so_far: Dataset,
    cache: Path,
    force: bool,
    progress: bool,
    *,
    locks: LockChain,
    ray_address: str | None = None,
    random_samples: int | None = None,
    shared: RoundWorkers | None = None,
) -> tuple[Dataset, bool]:
    """Round r's transitions (collected on the model of ``prev`` unless cached, on Ray with
    ``ray_address``), their figures in the meta; whether they were collected now. The samples of
    ``data_so_far`` after the first ``random_samples`` are the earlier rounds' closed loops.
    ``shared``: the aggregation's episode processes (:class:`RoundWorkers`)."""
    data_path = cache / f"round-{h}.npz"
    locks.take(data_path)
    if not force and data_path.exists():
        return dataset_mod.load(data_path), False
    t0 = time.monotonic()
    earlier = dataset_mod.tail(data_so_far, random_samples) if random_samples is not None else None
    episodes = closed_loop_episodes(
        problem, prev.export_dir, prev.checkpoint, r, progress, ray_address, earlier, shared=shared
    )
    new = transitions(episodes, problem.env.dt, int(data_so_far.traj.max()) + 1)
    before = _with_loss_weight(prev.checkpoint, data_so_far, problem)
    new.meta = {
        "hash": h,
        "round": r,
        **figures(episodes),
        "new_samples": new.samples,
        "samples_before": data_so_far.samples,
        "loss_on_new_data": train_mod.dataset_loss(before, new),  # before training on it
        "val_loss_before": float(prev.checkpoint["val_loss"]),
        "collect_s": time.monotonic() - t0,
    }
    new.meta["horizon_error_median"], new.meta["horizon_error_p90"] = horizon_error(problem, prev.checkpoint, new)
    dataset_mod.save(new, data_path)
    return new, True


def run_round(
    problem: Problem,
    r: int,
    h: str,
    prev: Artifacts,
    data_so_far: Dataset,
    cache: Path,
    force: bool,
    progress: bool,
    random_samples: int = 0,
    *,
    locks: LockChain,
    ray_address: str | None = None,
    shared: RoundWorkers | None = None,
) -> tuple[Round, Dataset, bool]:
    """Round r: its transitions (collected unless cached), the model retrained on everything
    so far (unless cached), its export. The samples after the first ``random_samples`` (the
    random-control data's) are the closed loop's, drawn ``aggregation.repeat`` times per epoch.
    Returns the round, the data so far, whether anything was built. ``ray_address``: the episodes
    and the fits on Ray."""
    data_path, ckpt_path = cache / f"round-{h}.npz", cache / f"round-{h}.pt"
    new, built = collect_round(
        problem, r, h, prev, data_so_far, cache, force, progress,
        locks=locks, ray_address=ray_address, random_samples=random_samples, shared=shared,
    )  # fmt: skip
    data_now = concat([data_so_far, new])
    locks.take(ckpt_path)
    checkpoint = None
    if not force and not built and ckpt_path.exists():
        checkpoint = train_mod.load_checkpoint(ckpt_path)
        if checkpoint.get("hash") != h or checkpoint.get("samples") != data_now.samples:
            _log(f"{ckpt_path}: does not match round {r} (hash or samples); retraining", progress)
            checkpoint = None
    if checkpoint is None:
        _log(
            f"round {r}: retraining on {data_now.samples} samples ({new.samples} new) from the previous weights",
            progress,
        )
        t0 = time.monotonic()
        checkpoint = _retrain(problem, prev.checkpoint, data_now, random_samples, progress, ray_address)
        checkpoint.update(hash=h, round=r, train_s=time.monotonic() - t0)
        train_mod.save_checkpoint(checkpoint, ckpt_path)
        built = True
    export_dir = cache / f"export-{export_hash(h, problem.ocp.fd_method)}"
    locks.take(export_dir)
    t0 = time.monotonic()
    built |= export(checkpoint, export_dir, export_hash(h, problem.ocp.fd_method), problem.ocp.fd_method, built)
    m = {
        **new.meta,
        "samples": data_now.samples,
        "val_loss": float(checkpoint["val_loss"]),
        "train_loss": float(checkpoint["train_loss"]),
        "train_s": float(checkpoint.get("train_s", float("nan"))),
        "reused": not built,
    }
    horizon = (
        f", {rounds_problem(problem).ocp.horizon}-step prediction error {m['horizon_error_median']:.3g} median"
        if "horizon_error_median" in m
        else ""
    )  # (not in the rounds cached before 0.7)
    _log(
        f"round {r}: success {m['success_rate']:.2f} of {m['episodes']} noisy episodes, loss on the new data "
        f"{m['loss_on_new_data']:.4g}{horizon} (validation loss before {m['val_loss_before']:.4g}, after "
        f"{m['val_loss']:.4g})",
        progress,
    )
    return Round(h, data_path, ckpt_path, export_dir, checkpoint, m), data_now, built


def _retrain(
    problem: Problem, previous: dict, data: Dataset, random_samples: int, progress: bool, ray_address: str | None
) -> dict:
    """The previous checkpoint's model retrained on ``data`` (the samples after the first
    ``random_samples`` drawn ``aggregation.repeat`` times per epoch); with ``train.members``,
    every member from its own weights, averaged again; on Ray with ``ray_address``."""
    agg = problem.data.aggregation
    repeat = None
    if agg.repeat > 1:
        repeat = np.where(np.arange(data.samples) >= random_samples, agg.repeat, 1)
    retrain = dict(epochs=agg.epochs, lr=agg.lr, rollout_steps=agg.rollout_steps, repeat=repeat)
    if problem.train.members > 1:
        return members_mod.refit(
            previous, data, problem.model, problem.train, progress, ray_address=ray_address, **retrain
        )
    init = train_mod.retrain_state(previous)
    return members_mod.fit_one(data, problem.model, problem.train, progress, ray_address, init_state=init, **retrain)


def aggregate(
    problem: Problem,
    first: Artifacts,
    results_dir: str | Path = "results",
    force: bool = False,
    progress: bool = True,
    locks: LockChain | None = None,
    ray_address: str | None = None,
) -> Artifacts:
    """Run (or reuse) the rounds of ``data.aggregation`` after ``first`` (the random-control
    data's artifacts); return the last round's artifacts (``select: best``: the best model's), one
    metrics entry per round in ``rounds``. ``locks``: the chain that holds the lock of ``first``'s
    export (``snocp.runs.pipeline.build``'s), continued through the rounds; without it, a chain of its own.
    ``ray_address``: the rounds' episodes and the fits on Ray (the same rounds)."""
    with LockChain(progress) if locks is None else nullcontext(locks) as chain, RoundWorkers(problem) as shared:
        return _aggregate(problem, first, results_dir, force, progress, chain, ray_address, shared)


def _aggregate(
    problem: Problem,
    first: Artifacts,
    results_dir: str | Path,
    force: bool,
    progress: bool,
    locks: LockChain,
    ray_address: str | None = None,
    shared: RoundWorkers | None = None,
) -> Artifacts:
    agg = problem.data.aggregation
    cache = Path(results_dir) / "cache"
    data_so_far = dataset_mod.load(first.data_path)
    first_samples = data_so_far.samples
    blob = loop_blob(problem)

    def scored(model_hash: str, art: Artifacts) -> dict:
        return score(
            problem, model_hash, art.export_dir, art.checkpoint, cache, blob,
            force=force, progress=progress, locks=locks, ray_address=ray_address, shared=shared,
        )  # fmt: skip

    monotone = Monotone(first, scored) if agg.select == "monotone" else None
    prev, rounds, built, models = first, [], list(first.built), [first]
    for r, h in enumerate(round_hashes(problem, first.checkpoint["hash"]), start=1):
        rnd, data_so_far, made = run_round(
            problem,
            r,
            h,
            monotone.model if monotone else prev,  # monotone: the selected model collects
            data_so_far,
            cache,
            force,
            progress,
            random_samples=first_samples,
            locks=locks,
            ray_address=ray_address,
            shared=shared,
        )
        if made:
            built.append(f"round {r}")
        prev = Artifacts(rnd.data_path, rnd.checkpoint_path, rnd.export_dir, rnd.checkpoint, built)
        models.append(prev)
        if monotone:
            rnd.metrics.update(monotone.offer(r, h, prev))
            _log(Monotone.line(r, rnd.metrics), progress)
        rounds.append(rnd.metrics)
    if monotone:
        return replace(monotone.model, built=built, rounds=rounds, selection=monotone.selection(agg.seed))
    if agg.select == "last":
        return replace(prev, rounds=rounds)
    return _select_best(
        problem, first, prev, models, rounds, data_so_far, cache, built, force, progress, locks, ray_address,
        first_samples, shared,
    )  # fmt: skip


def _select_best(
    problem: Problem,
    first: Artifacts,
    prev: Artifacts,
    models: list[Artifacts],
    rounds: list[dict],
    data_so_far: Dataset,
    cache: Path,
    built: list[str],
    force: bool,
    progress: bool,
    locks: LockChain,
    ray_address: str | None,
    random_samples: int,
    shared: RoundWorkers | None = None,
) -> Artifacts:
    """``select: best``: one more batch of episodes measures the last round's model; the model
    whose own episodes did best is returned."""
    agg = problem.data.aggregation
    r = agg.rounds + 1
    h = round_hashes(problem, first.checkpoint["hash"], r)[-1]
    last, made = collect_round(
        problem, r, h, prev, data_so_far, cache, force, progress,
        locks=locks, ray_address=ray_address, random_samples=random_samples, shared=shared,
    )  # fmt: skip
    if made:
        built.append(f"measure round {agg.rounds}")
    # The episodes of round k + 1 are the model of round k's (k = 0: the first model's).
    measured = [{k: m[k] for k in ("success_rate", "final_error_median", "episodes")} for m in rounds + [last.meta]]
    k = select(measured)
    for i, m in enumerate(rounds):
        m["model_success"] = measured[i + 1]["success_rate"]  # the closed loop of this round's model
    _log(
        f"selected the {'first model' if k == 0 else f'model of round {k}'}: success {measured[k]['success_rate']:.2f} "
        f"of its {measured[k]['episodes']} episodes (the last round's model: {measured[-1]['success_rate']:.2f})",
        progress,
    )
    best = models[k]
    selection = {
        "selected_round": k,
        "first_model_success": measured[0]["success_rate"],
        "measure": {
            key: last.meta.get(key)
            for key in (
                "hash",
                "round",
                "episodes",
                "success_rate",
                "final_error_median",
                "terminated_episodes",
                "samples_before",
                "loss_on_new_data",
                "val_loss_before",
                "horizon_error_median",
            )
        },
    }
    return Artifacts(best.data_path, best.checkpoint_path, best.export_dir, best.checkpoint, built, rounds, selection)
