"""Independently fitted members, averaged (``train.members``): K fits of the same model on the same
data, member k with the seed ``train.seed + k`` (its own initial weights, batches and
train/validation split), and their mean as the model.

The mean of structured models is structured (A = mean A_k, B = mean B_k, f = A (x - x_o) + B u),
and ``snocp.model.net.average_state_dicts`` writes it as one net K times as wide, so the export, the
MPC and every checkpoint reader take it as any other model. The checkpoint keeps each member's
trained weights for retraining (data aggregation retrains every member from its own weights, with
its own seed, and averages again).

Why not ``model.ensemble``: there the members differ only in their initial weights and are judged
together (one split, the same batches, the epoch of the best mean). On the 10-link chain three
seeds' models averaged gave 60/80 held out against 50, 18 and 45 for the members, and
``model.ensemble: 3`` 2/10 (docs/studies/chain-n10.md). Member k is cached as the one model of
the seed ``train.seed + k``, so ``snocp sweep PROBLEM --set train.members=1 --set train.seed=S``
runs the member of seed S alone on held-out episodes, from the cache.

The members' fits are independent, so ``train.processes`` > 1 runs them side by side in spawned
processes (the same fits as one after the other; each fit uses ``train.threads`` threads), and
with a Ray address they run as Ray tasks, all at once where the cluster has room: each asks for
``train.threads`` CPUs and, where the cluster has GPUs, one GPU (the fit's device is
``train.device``'s); a task whose worker dies runs again (``RAY_RETRIES``). The same fits again.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np
import torch

from snocp.data.dataset import Dataset
from snocp.model import losses
from snocp.model import train as train_mod
from snocp.model.net import NORMALIZATION, average_state_dicts, fold_normalization
from snocp.problem import ModelConfig, TrainConfig

RAY_RETRIES = 3  # a fit whose worker died (its node lost, the OOM killer) runs again, this many times


def member_train(train_cfg: TrainConfig, k: int) -> TrainConfig:
    """Member k's training settings: one model, seed ``train.seed + k``."""
    return replace(train_cfg, seed=train_cfg.seed + k, members=1, processes=1)


def _fit(job: tuple) -> dict:
    dataset, model_cfg, train_cfg, progress, label, kwargs = job
    return train_mod.fit(dataset, model_cfg, train_cfg, progress, label=label, **kwargs)


def fit_members(
    dataset: Dataset,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    which: list[int],
    progress: bool = True,
    init_states: list[dict] | None = None,
    on_fit: Callable[[int, dict], None] | None = None,
    ray_address: str | None = None,
    **kwargs,
) -> list[dict]:
    """The fits of the members ``which`` (indices k, seed ``train.seed + k``), from ``init_states``
    (one per member) if given; ``kwargs`` as ``train.fit``'s (epochs, lr, rollout_steps, repeat).
    ``on_fit(k, checkpoint)`` is called as each fit is done (in order), before the next ones end.
    ``ray_address`` ("local", or a Ray cluster's address): the fits as Ray tasks."""
    K = train_cfg.members
    jobs = [
        (
            dataset,
            model_cfg,
            member_train(train_cfg, k),
            progress,
            f"train member {k + 1}/{K}",
            {**kwargs, "init_state": init_states[i] if init_states else None},
        )
        for i, k in enumerate(which)
    ]
    out = []

    def collect(results) -> None:
        for k, ckpt in zip(which, results):
            if on_fit is not None:
                on_fit(k, ckpt)
            out.append(ckpt)

    if ray_address is not None and jobs:
        collect(_fits_on_ray(jobs, ray_address))
    elif train_cfg.processes > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(min(train_cfg.processes, len(jobs))) as pool:
            collect(pool.imap(_fit, jobs, chunksize=1))
    else:
        collect(map(_fit, jobs))  # lazily: each fit is handed over before the next starts
    return out


def fit_one(
    dataset: Dataset,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    progress: bool = True,
    ray_address: str | None = None,
    **kwargs,
) -> dict:
    """One model's fit (``train.members: 1``), ``kwargs`` as ``train.fit``'s; with ``ray_address``
    a Ray task as a member's (its resources, its retries): the same fit."""
    job = (dataset, model_cfg, train_cfg, progress, "train", kwargs)
    if ray_address is None:
        return _fit(job)
    [checkpoint] = list(_fits_on_ray([job], ray_address))
    return checkpoint


def _fits_on_ray(jobs: list[tuple], address: str):
    """The fits of ``jobs`` as Ray tasks (the dataset put in the object store once), their
    checkpoints in the jobs' order; the tasks still running are cancelled if this stops early
    (a fit's error, an interrupt, the caller done with it), never one that has finished: a
    ``ray.cancel`` that lands while Ray still handles a finished task's reply ends this process
    (RAY_CHECK "Tried to complete task that was not pending": exit 1, no traceback; ray-project/ray#54798)."""
    import ray  # deferred: ray

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False if address == "local" else None)
    cluster = ray.cluster_resources()
    resources: dict = {"num_cpus": max(1, min(jobs[0][2].threads, int(cluster.get("CPU", 1))))}
    if cluster.get("GPU", 0) >= 1:
        resources["num_gpus"] = 1
    task = ray.remote(_fit_task).options(max_retries=RAY_RETRIES, **resources)
    data = ray.put(jobs[0][0])
    refs = [task.remote(data, job[1:]) for job in jobs]
    got = 0  # the fits handed over so far
    try:
        for ref in refs:
            fit = ray.get(ref)
            got += 1
            yield fit
    except BaseException as exc:  # an interrupt, a failed fit (its own error raised), GeneratorExit: the rest cancelled
        rest = refs[got:]
        for ref in ray.wait(rest, num_returns=len(rest), timeout=0)[1] if rest else ():
            ray.cancel(ref)  # those not finished
        cause = getattr(exc, "cause", None)
        if isinstance(exc, ray.exceptions.RayTaskError) and isinstance(cause, BaseException):
            raise cause from exc
        raise


def _fit_task(dataset: Dataset, job: tuple) -> dict:
    """A member's fit in a Ray worker. The dataset's arrays come read-only from the object store;
    copied, the tensors made from them are writable as in a local fit."""
    arrays = {f.name: np.array(getattr(dataset, f.name)) for f in fields(dataset) if f.name != "meta"}
    return _fit((replace(dataset, **arrays), *job))


def average(members: list[dict], dataset: Dataset, train_cfg: TrainConfig) -> dict:
    """The members' mean as one checkpoint. Its ``val_loss`` is the mean's loss on the samples in
    every member's validation split (data none of them trained on; nan if there are none), its
    ``train_loss`` the members' mean; ``members`` keeps each one's seed, losses and trained weights."""
    first = members[0]
    ckpt = {k: v for k, v in first.items() if k not in ("state_dict", "train_state", "history")}
    ckpt["state_dict"] = average_state_dicts([m["state_dict"] for m in members])
    ckpt["model"] = {**first["model"], "hidden": [len(members) * h for h in first["model"]["hidden"]]}
    ckpt["members"] = [
        {
            "seed": m["train"]["seed"],
            "val_loss": m["val_loss"],
            "train_loss": m["train_loss"],
            "hash": m.get("hash"),
            "state": train_mod.retrain_state(m),
            "history": m["history"],
        }
        for m in members
    ]
    common = None
    for m in members:
        _, va = train_mod.split(dataset, train_cfg.val_fraction, m["train"]["seed"])
        common = va if common is None else np.intersect1d(common, va)
    model = train_mod.build_model(ckpt)
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(dataset, k)[common])).double() for k in ("x", "u", "xdot")}
    w = first.get("loss_weight")
    with torch.no_grad():
        val = (
            float(
                losses.loss_fn(
                    model, t["x"], t["u"], t["xdot"], None if w is None else torch.tensor(w, dtype=torch.float64)
                )
            )
            if len(common)
            else float("nan")
        )
    ckpt.update(
        val_loss=val,
        val_samples=int(len(common)),
        train_loss=float(np.mean([m["train_loss"] for m in members])),
        member_val_losses=[float(m["val_loss"]) for m in members],
        jacobian_gap=(
            losses.relative_jacobian_gap(model, t["x"][:2000], t["u"][:2000]) if len(common) else float("nan")
        ),
    )
    for key in ("val_rollout_loss", "val_objective"):
        ckpt.pop(key, None)  # the first member's: not the mean's
    return ckpt


def refit(
    checkpoint: dict,
    dataset: Dataset,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    progress: bool = True,
    ray_address: str | None = None,
    **kwargs,
) -> dict:
    """Every member of ``checkpoint`` retrained from its own weights on ``dataset``, averaged again
    (the fits as Ray tasks with ``ray_address``)."""
    states = [m["state"] for m in checkpoint["members"]]
    which = list(range(len(states)))
    fits = fit_members(dataset, model_cfg, train_cfg, which, progress, states, ray_address=ray_address, **kwargs)
    return average(fits, dataset, train_cfg)


def member_models(checkpoint: dict) -> list[torch.nn.Module]:
    """Each member of a ``train.members`` checkpoint as a model of its own (float64, eval mode)."""
    members = checkpoint.get("members")
    if not members:
        raise ValueError("the checkpoint holds no members (train.members: 1)")
    K = len(members)
    model_cfg = {**checkpoint["model"], "hidden": [h // K for h in checkpoint["model"]["hidden"]]}
    out = []
    for m in members:
        state = m["state"]
        if any(k in NORMALIZATION for k in state):
            state = fold_normalization(state)
        out.append(train_mod.build_model({**checkpoint, "model": model_cfg, "state_dict": state}))
    return out


def disagreement(checkpoint: dict, x: np.ndarray, u: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """The members' disagreement at each (x, u): the norm over the xdot entries of the members'
    standard deviation about their mean (the model), each entry divided by ``scale`` (its spread
    in the data), so that no entry dominates by its units. The epistemic part of the model's
    error, as PETS's ensembles measure it: large where the data did not pin the model down."""
    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
    ut = torch.from_numpy(np.ascontiguousarray(u, dtype=np.float64))
    with torch.no_grad():
        preds = torch.stack([m(xt, ut) for m in member_models(checkpoint)])  # (K, n, N)
    spread = preds.std(dim=0, correction=0).numpy() / np.maximum(np.asarray(scale, dtype=np.float64), 1e-12)
    return np.linalg.norm(spread, axis=1)
