"""Fitting the structured network: loss 1/2 ||f(x, u) - xdot||^2, Adam, a train/validation split.

The split is by trajectory (whole rollouts go to one side), so the validation loss measures
prediction on unseen rollouts rather than on neighbours of training samples. The checkpoint
keeps the weights with the lowest validation loss, the loss history, and the config that made it.
"""
from __future__ import annotations

import os
from dataclasses import asdict

import numpy as np
import torch

from snocp.artifacts import atomic_path
from snocp.progress import bar as progress_bar
from snocp.config import ModelConfig, TrainConfig
from snocp.data import Dataset
from snocp.model import StructuredDynamics


def loss_fn(model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor, xdot: torch.Tensor,
            weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over samples of 1/2 ||f(x, u) - xdot||^2 (the paper's sum, divided by the count);
    with ``weight``, each entry's error is multiplied by its weight first."""
    err = model(x, u) - xdot
    if weight is not None:
        err = err * weight
    return 0.5 * (err ** 2).sum(dim=-1).mean()


JACOBIAN_BATCH = 64


def jacobian_gap(model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(df/dx - A, df/du - B) at every sample, (batch, nx, nx) and (batch, nx, nu): how far the
    subnets' A, B are from the Jacobian of the model's own f = A (x - x_o) + B u
    (= dA/dx (x - x_o) + dB/dx u and its u-counterpart). Differentiable in the weights."""
    def f_one(xi, ui):
        return model(xi.unsqueeze(0), ui.unsqueeze(0)).squeeze(0)

    fx, fu = torch.func.vmap(torch.func.jacfwd(f_one, argnums=(0, 1)))(x, u)
    A, B = model.AB(x, u)
    return fx - A, fu - B


def jacobian_loss(model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor,
                  weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over samples of 1/2 (||df/dx - A||_F^2 + ||df/du - B||_F^2), rows scaled like the fit
    loss's entries when ``weight`` is given."""
    gx, gu = jacobian_gap(model, x, u)
    if weight is not None:
        gx, gu = gx * weight[:, None], gu * weight[:, None]
    return 0.5 * ((gx ** 2).sum(dim=(-2, -1)) + (gu ** 2).sum(dim=(-2, -1))).mean()


def relative_jacobian_gap(model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor) -> float:
    """Median over samples of ||df/dx - A||_F / ||df/dx||_F (the model against itself)."""
    with torch.no_grad():
        gx, _ = jacobian_gap(model, x, u)
        A, _ = model.AB(x, u)
        fx = gx + A
        return float(torch.median(gx.flatten(1).norm(dim=1) / fx.flatten(1).norm(dim=1).clamp_min(1e-12)))


def split(dataset: Dataset, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the training and validation halves, split by trajectory."""
    rng = np.random.default_rng(seed)
    trajs = np.unique(dataset.traj)
    rng.shuffle(trajs)
    n_val = max(1, int(round(val_fraction * len(trajs)))) if len(trajs) > 1 else 0
    val_trajs = set(trajs[:n_val].tolist())
    is_val = np.array([t in val_trajs for t in dataset.traj])
    if n_val == 0:  # a single trajectory: split its samples instead
        is_val = rng.random(dataset.samples) < val_fraction
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def loss_weight(dataset: Dataset, train_idx: np.ndarray, train_cfg: TrainConfig) -> torch.Tensor | None:
    """The per-entry weight of the loss: 1 / std of each xdot entry on the training half with
    ``normalize_loss`` (entries differ in scale by orders of magnitude: angle rates ~1,
    accelerations ~30, and unweighted the small ones are left unfit), else None."""
    if not train_cfg.normalize_loss:
        return None
    return 1.0 / torch.from_numpy(dataset.xdot[train_idx]).double().std(dim=0).clamp_min(1e-8)


def dataset_loss(checkpoint: dict, dataset: Dataset) -> float:
    """The loss of the checkpoint's model on every sample of ``dataset``, in the units of its own
    validation loss (the per-entry weight it was trained with)."""
    model = build_model(checkpoint)
    w = checkpoint.get("loss_weight")
    weight = torch.tensor(w, dtype=torch.float64) if w is not None else None
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(dataset, k))).double() for k in ("x", "u", "xdot")}
    with torch.no_grad():
        return float(loss_fn(model, t["x"], t["u"], t["xdot"], weight))


def fit(dataset: Dataset, model_cfg: ModelConfig, train_cfg: TrainConfig, progress: bool = True,
        init_state: dict | None = None, epochs: int | None = None, lr: float | None = None) -> dict:
    """Train a StructuredDynamics on ``dataset``; return a checkpoint dict. ``init_state`` (a
    checkpoint's state_dict) starts from those weights instead of a fresh initialisation (data
    aggregation retrains from the previous round); ``epochs`` and ``lr`` override ``train_cfg``'s."""
    torch.manual_seed(train_cfg.seed)
    torch.set_num_threads(train_cfg.threads)   # small MLPs: one thread is fastest and never oversubscribes
    nx, nu = dataset.x.shape[1], dataset.u.shape[1]
    model = StructuredDynamics(nx, nu, model_cfg.hidden, model_cfg.activation, model_cfg.state_offset,
                               model_cfg.control_affine, model_cfg.wrap_indices).double()
    if init_state is not None:
        model.load_state_dict(init_state)
    tr, va = split(dataset, train_cfg.val_fraction, train_cfg.seed)
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(dataset, k))).double() for k in ("x", "u", "xdot")}
    weight = loss_weight(dataset, tr, train_cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr or train_cfg.lr)
    gen = torch.Generator().manual_seed(train_cfg.seed)
    history, best = [], (float("inf"), None, 0.0)
    bar = progress_bar(range(epochs or train_cfg.epochs), desc="train", unit="epoch", enabled=progress)
    for epoch in bar:
        model.train()
        perm = torch.from_numpy(tr)[torch.randperm(len(tr), generator=gen)]
        total = 0.0
        for start in range(0, len(perm), train_cfg.batch_size):
            idx = perm[start:start + train_cfg.batch_size]
            loss = loss_fn(model, t["x"][idx], t["u"][idx], t["xdot"][idx], weight)
            if train_cfg.jacobian_weight > 0:
                j = idx[:JACOBIAN_BATCH]   # the batch's first samples: the Jacobian costs nx + nu passes each
                loss = loss + train_cfg.jacobian_weight * jacobian_loss(model, t["x"][j], t["u"][j], weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        train_loss = total / max(1, len(perm))
        model.eval()
        with torch.no_grad():
            vi = torch.from_numpy(va)
            val_loss = float(loss_fn(model, t["x"][vi], t["u"][vi], t["xdot"][vi], weight)) if len(va) else train_loss
        if not np.isfinite(train_loss):
            raise FloatingPointError(f"training diverged at epoch {epoch} (loss {train_loss})")
        history.append({"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss})
        if val_loss < best[0]:
            best = (val_loss, {k: v.detach().clone() for k, v in model.state_dict().items()}, train_loss)
        bar.set_postfix(train=f"{train_loss:.3g}", val=f"{val_loss:.3g}")
    model.load_state_dict(best[1])
    vi = torch.from_numpy(va[:2000]) if len(va) else torch.from_numpy(tr[:2000])
    jac_gap = relative_jacobian_gap(model, t["x"][vi], t["u"][vi])
    return {"state_dict": best[1], "nx": nx, "nu": nu, "model": asdict(model_cfg), "train": asdict(train_cfg),
            "jacobian_gap": jac_gap,
            "loss_weight": None if weight is None else weight.tolist(),   # the loss's per-entry weight   # median ||df/dx - A||_F / ||df/dx||_F on (up to 2000) validation samples
            "train_loss": best[2], "val_loss": best[0], "history": history,
            "samples": dataset.samples, "train_samples": int(len(tr)), "val_samples": int(len(va))}


def build_model(checkpoint: dict) -> StructuredDynamics:
    model = StructuredDynamics(checkpoint["nx"], checkpoint["nu"], tuple(checkpoint["model"]["hidden"]),
                               checkpoint["model"]["activation"], checkpoint["model"].get("state_offset"),
                               checkpoint["model"].get("control_affine", False),
                               tuple(checkpoint["model"].get("wrap_indices", ()))).double()
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    return model


def save_checkpoint(checkpoint: dict, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        torch.save(checkpoint, tmp)


def load_checkpoint(path: str | os.PathLike) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)
