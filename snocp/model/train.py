"""Fitting the structured network: loss 1/2 ||f(x, u) - xdot||^2, Adam, a train/validation split.

The split is by trajectory (whole rollouts go to one side), so the validation loss measures
prediction on unseen rollouts rather than on neighbours of training samples. The checkpoint
keeps the weights with the lowest validation loss, the loss history, and the config that made it.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict

import numpy as np
import torch

from snocp.data.dataset import Dataset
from snocp.model.net import EnsembleDynamics, EnsembleMean, StructuredDynamics, fold_normalization, linear_normalization
from snocp.problem import ModelConfig, TrainConfig
from snocp.util.artifacts import atomic_path
from snocp.util.progress import bar as progress_bar


def loss_fn(
    model: StructuredDynamics,
    x: torch.Tensor,
    u: torch.Tensor,
    xdot: torch.Tensor,
    weight: torch.Tensor | None = None,
    pred: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean over samples of 1/2 ||f(x, u) - xdot||^2 (the paper's sum, divided by the count);
    with ``weight``, each entry's error is multiplied by its weight first. ``pred``: f(x, u)
    already computed (shared with ``control_loss``)."""
    err = (model(x, u) if pred is None else pred) - xdot
    if weight is not None:
        err = err * weight
    return 0.5 * (err**2).sum(dim=-1).mean()


JACOBIAN_BATCH = 64
DTYPES = {"float64": torch.float64, "float32": torch.float32}  # train.precision


def dataset_dt(dataset: Dataset) -> float:
    """The Euler step of the data: ``meta['dt']`` where the data records it, else the least-squares
    fit of x[i+1] - x[i] = dt xdot[i] over consecutive samples of one trajectory."""
    dt = dataset.meta.get("dt") if dataset.meta else None
    if dt:
        return float(dt)
    same = dataset.traj[1:] == dataset.traj[:-1]
    dx, xd = (dataset.x[1:] - dataset.x[:-1])[same], dataset.xdot[:-1][same]
    den = float((xd * xd).sum())
    if not same.any() or den == 0.0:
        raise ValueError("train.rollout_steps: the data has no consecutive samples to find its step dt from")
    return float((dx * xd).sum() / den)


def successors(dataset: Dataset, dt: float) -> np.ndarray:
    """succ[i] = i + 1 where sample i + 1 continues sample i's trajectory (same trajectory and
    x[i+1] = x[i] + dt xdot[i]), else -1: the chains an Euler rollout of the model can follow."""
    n = dataset.samples
    succ = np.full(n, -1, dtype=np.int64)
    if n < 2:
        return succ
    step = dataset.x[:-1] + dt * dataset.xdot[:-1]
    scale = 1e-6 * (1.0 + np.abs(dataset.x[1:]))
    ok = (dataset.traj[1:] == dataset.traj[:-1]) & np.all(np.abs(dataset.x[1:] - step) <= scale, axis=1)
    succ[:-1][ok] = np.arange(1, n)[ok]
    return succ


def window_index(succ: np.ndarray, starts: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The starts from which ``steps`` consecutive transitions exist, and their (len, steps) sample
    indices (row j: start j, its successor, ...)."""
    idx = [np.asarray(starts, dtype=np.int64)]
    for _ in range(steps - 1):
        nxt = succ[idx[-1]]
        keep = nxt >= 0
        idx = [i[keep] for i in idx] + [nxt[keep]]
    return idx[0], np.stack(idx, axis=1)


def rollout_loss(
    model: StructuredDynamics, windows: torch.Tensor, t: dict, dt: float, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """The multi-step prediction loss: from each window's first state, H explicit Euler steps of
    the model under the recorded controls (as the MPC predicts), and the mean over the H steps and
    the windows of 1/2 ||(x_hat_k - x_k) / (k dt)||^2 (entries weighted as the one-step loss's), x_k
    the recorded state after k steps: the error of the mean xdot over k steps, in the one-step
    loss's units. For H = 1 this is exactly ``loss_fn``; for H > 1 an error
    that grows along the prediction (a spurious unstable mode of A, a drift) costs what it does to
    the plan, which the one-step loss does not see."""
    xh = t["x"][windows[:, 0]]
    total = 0.0
    H = windows.shape[1]
    for k in range(H):
        i = windows[:, k]
        xh = xh + dt * model(xh, t["u"][i])
        err = (xh - (t["x"][i] + dt * t["xdot"][i])) / ((k + 1) * dt)
        if weight is not None:
            err = err * weight
        total = total + 0.5 * (err**2).sum(dim=-1).mean()
    return total / H


def jacobian_gap(model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(df/dx - A, df/du - B) at every sample, (batch, nx, nx) and (batch, nx, nu): how far the
    subnets' A, B are from the Jacobian of the model's own f = A (x - x_o) + B u
    (= dA/dx (x - x_o) + dB/dx u and its u-counterpart). Differentiable in the weights."""

    def f_one(xi, ui):
        return model(xi.unsqueeze(0), ui.unsqueeze(0)).squeeze(0)

    fx, fu = torch.func.vmap(torch.func.jacfwd(f_one, argnums=(0, 1)))(x, u)
    A, B = model.AB(x, u)
    return fx - A, fu - B


def jacobian_loss(
    model: StructuredDynamics, x: torch.Tensor, u: torch.Tensor, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean over samples of 1/2 (||df/dx - A||_F^2 + ||df/du - B||_F^2), rows scaled like the fit
    loss's entries when ``weight`` is given."""
    gx, gu = jacobian_gap(model, x, u)
    if weight is not None:
        gx, gu = gx * weight[:, None], gu * weight[:, None]
    return 0.5 * ((gx**2).sum(dim=(-2, -1)) + (gu**2).sum(dim=(-2, -1))).mean()


def control_metric(x: torch.Tensor, u: torch.Tensor, xdot: torch.Tensor, dx: torch.Tensor, rows: tuple) -> torch.Tensor:
    """The fixed metric of ``control_loss``: the inverse of the rows ``rows`` of B_0, the B of the
    least-squares linear model xdot = A_0 dx + B_0 u of the training samples (square: one row per
    control; for a mechanical system about M(q)^-1 on the accelerations, so its inverse about M)."""
    stats = linear_normalization(x, u, xdot, dx, control_affine=True)
    B0 = stats["B_shift"].reshape(x.shape[1], u.shape[1])[list(rows)]
    if torch.linalg.matrix_rank(B0) < B0.shape[0]:
        raise ValueError(f"train.control_loss_rows: the least-squares B has no inverse on the rows {list(rows)}")
    return torch.linalg.inv(B0)


def control_loss(
    model: StructuredDynamics,
    x: torch.Tensor,
    u: torch.Tensor,
    xdot: torch.Tensor,
    rows: tuple,
    metric: torch.Tensor,
    u_weight: torch.Tensor,
    pred: torch.Tensor | None = None,
) -> torch.Tensor:
    """The one-step error in control space (``train.control_loss_weight``): the error of xdot on the
    rows ``rows`` (e.g. a mechanical system's accelerations) mapped by ``metric`` (``control_metric``,
    about the inertia M), each control's entry times ``u_weight`` (1 / its spread); the mean of 1/2
    its squared norm. The one-step loss weighs each direction of B by the acceleration it gives, so
    a direction in which full torque barely moves the system (the 10-link chain turning as one body)
    is fit to no relative accuracy: there the learned B overstated the motion 1.9-3.7x (docs/studies/chain-n10.md).
    Mapped by about M, an error counts by the torque it would take, in every direction alike.
    A fixed metric, not the learned B's inverse: through that one the fits diverged (near-singular B)."""
    e = (xdot - (model(x, u) if pred is None else pred))[..., list(rows)]
    return 0.5 * (((e @ metric.T) * u_weight) ** 2).sum(dim=-1).mean()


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


def _drawn(idx: np.ndarray, repeat: np.ndarray | None) -> np.ndarray:
    """The sample indices ``idx`` with each one repeated ``repeat[i]`` times (``fit``'s ``repeat``)."""
    return idx if repeat is None else np.repeat(idx, np.asarray(repeat, dtype=np.int64)[idx])


def epoch_lr(lr: float, lr_final: float | None, epoch: int, epochs: int) -> float:
    """Adam's rate in ``epoch`` (0-based) of ``epochs``: ``lr`` throughout, or with ``lr_final``
    (``train.lr_final``) a half cosine from ``lr`` at the first epoch to ``lr_final`` at the last.
    The common schedule to end a fit in a minimum rather than bouncing around one at a constant
    rate; on the 10-link chain it fit the training data closer and controlled worse (docs/studies/chain-n10.md)."""
    if lr_final is None or epochs <= 1:
        return lr
    lo = min(lr_final, lr)  # a round's lower retraining rate (data.aggregation.lr) decays to at most itself
    return lo + 0.5 * (lr - lo) * (1.0 + math.cos(math.pi * epoch / (epochs - 1)))


def fit(
    dataset: Dataset,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    progress: bool = True,
    init_state: dict | None = None,
    epochs: int | None = None,
    lr: float | None = None,
    rollout_steps: int | None = None,
    repeat: np.ndarray | None = None,
    label: str = "train",
) -> dict:
    """Train a StructuredDynamics on ``dataset``; return a checkpoint dict. ``init_state`` (a
    checkpoint's state_dict) starts from those weights instead of a fresh initialisation (data
    aggregation retrains from the previous round); ``epochs``, ``lr`` and ``rollout_steps``
    override ``train_cfg``'s; ``repeat`` (an int per sample) draws each training sample that many
    times per epoch, and counts each validation sample that many times (data aggregation weights
    its closed-loop samples so).

    With ``rollout_steps`` H > 1, every H-th batch adds the multi-step loss (``rollout_loss``) of
    the windows of H consecutive transitions that start at the batch's samples, times
    ``rollout_weight`` (so an epoch costs about twice the one-step loss's, whatever H: H model
    passes on every H-th batch), and the checkpoint keeps the epoch with the lowest validation
    one-step + rollout loss (``val_objective``); ``val_loss`` stays the one-step loss."""
    torch.manual_seed(train_cfg.seed)
    torch.set_num_threads(train_cfg.threads)  # small MLPs: one thread is fastest and never oversubscribes
    dtype = DTYPES[train_cfg.precision]
    nx, nu = dataset.x.shape[1], dataset.u.shape[1]
    K = int(model_cfg.ensemble)
    normalize = bool(model_cfg.normalize)
    args = (
        nx,
        nu,
        model_cfg.hidden,
        model_cfg.activation,
        model_cfg.state_offset,
        model_cfg.control_affine,
        model_cfg.wrap_indices,
        normalize,
    )
    if K > 1:
        ensemble = EnsembleDynamics(K, *args).to(dtype)
        if init_state is not None:
            if not any(k.startswith("A_net.weights.") for k in init_state):
                raise ValueError(
                    "model.ensemble: retraining needs the members' weights (a checkpoint's "
                    "'train_state'), not the merged network's"
                )
        model, predict = ensemble, EnsembleMean(ensemble)  # trained: each member's loss; judged: their mean
    else:
        model = predict = StructuredDynamics(*args).to(dtype)
    if normalize and init_state is not None and "in_scale" not in init_state:
        raise ValueError("model.normalize: retraining needs the normalized weights (a checkpoint's 'train_state')")
    tr, va = split(dataset, train_cfg.val_fraction, train_cfg.seed)
    # With repeat, the validation loss counts each sample as often as the epoch draws it, so the
    # epoch kept is the best one of the objective trained (not of the unweighted mix)
    va_drawn = _drawn(va, repeat)
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(dataset, k))).to(dtype) for k in ("x", "u", "xdot")}
    if init_state is not None:  # retraining keeps the first model's normalization (it is in the state)
        model.load_state_dict(init_state)
    elif normalize:  # from the training half only, as the loss weight
        ti = torch.from_numpy(tr)
        model.set_normalization(
            linear_normalization(
                t["x"][ti],
                t["u"][ti],
                t["xdot"][ti],
                StructuredDynamics.offset_error(model, t["x"][ti]),
                model_cfg.control_affine,
                tuple(model_cfg.zero_A_columns),
            )
        )
    weight = loss_weight(dataset, tr, train_cfg)
    weight = None if weight is None else weight.to(dtype)
    c_w, c_rows = train_cfg.control_loss_weight, train_cfg.control_loss_rows
    if c_w > 0:  # the metric and each control's spread from the training half, as the loss weight
        ti = torch.from_numpy(tr)
        xt = t["x"][ti].double()
        metric = control_metric(
            xt, t["u"][ti].double(), t["xdot"][ti].double(), StructuredDynamics.offset_error(model, xt).double(), c_rows
        ).to(dtype)
        u_weight = (1.0 / t["u"][ti].std(dim=0).clamp_min(1e-8)).to(dtype)
    H = int(rollout_steps or train_cfg.rollout_steps)
    if H > 1:
        dt = dataset_dt(dataset)
        succ = successors(dataset, dt)
        has_window = np.zeros(dataset.samples, dtype=bool)
        has_window[window_index(succ, np.arange(dataset.samples), H)[0]] = True
        _, val_windows = window_index(succ, va_drawn, H)
        val_windows = torch.from_numpy(val_windows)
    drawn = _drawn(tr, repeat)
    lr0, n_epochs, lr_final, decay = (
        lr or train_cfg.lr,
        epochs or train_cfg.epochs,
        train_cfg.lr_final,
        train_cfg.weight_decay,
    )
    opt = (
        torch.optim.AdamW(model.parameters(), lr=lr0, weight_decay=decay)
        if decay > 0
        else torch.optim.Adam(model.parameters(), lr=lr0)
    )
    gen = torch.Generator().manual_seed(train_cfg.seed)
    history, best = [], (float("inf"), None, 0.0, {})
    bar = progress_bar(range(n_epochs), desc=label, unit="epoch", enabled=progress)
    for epoch in bar:
        for group in opt.param_groups:
            group["lr"] = epoch_lr(lr0, lr_final, epoch, n_epochs)
        model.train()
        perm = torch.from_numpy(drawn)[torch.randperm(len(drawn), generator=gen)]
        total = 0.0
        for start in range(0, len(perm), train_cfg.batch_size):
            idx = perm[start : start + train_cfg.batch_size]
            xb, ub, xdb = t["x"][idx], t["u"][idx], t["xdot"][idx]
            pred = model(xb, ub)
            loss = loss_fn(model, xb, ub, xdb, weight, pred=pred)
            if train_cfg.jacobian_weight > 0:
                j = idx[:JACOBIAN_BATCH]  # the batch's first samples: the Jacobian costs nx + nu passes each
                loss = loss + train_cfg.jacobian_weight * jacobian_loss(predict, t["x"][j], t["u"][j], weight)
            if c_w > 0:
                loss = loss + c_w * control_loss(model, xb, ub, xdb, c_rows, metric, u_weight, pred=pred)
            if H > 1 and (start // train_cfg.batch_size) % H == 0:
                s0 = idx[torch.from_numpy(has_window[idx.numpy()])]
                if len(s0):
                    _, w = window_index(succ, s0.numpy(), H)
                    loss = loss + train_cfg.rollout_weight * rollout_loss(model, torch.from_numpy(w), t, dt, weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        train_loss = total / max(1, len(perm))
        model.eval()
        with torch.no_grad():
            vi = torch.from_numpy(va_drawn)
            val_pred = predict(t["x"][vi], t["u"][vi])
            val_loss = (
                float(loss_fn(predict, t["x"][vi], t["u"][vi], t["xdot"][vi], weight, pred=val_pred))
                if len(va)
                else train_loss
            )
            entry = {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "lr": opt.param_groups[0]["lr"]}
            objective = val_loss
            if H > 1 and len(val_windows):
                entry["val_rollout_loss"] = float(rollout_loss(predict, val_windows, t, dt, weight))
                objective = val_loss + train_cfg.rollout_weight * entry["val_rollout_loss"]
            if c_w > 0 and len(va):
                entry["val_control_loss"] = float(
                    control_loss(
                        predict, t["x"][vi], t["u"][vi], t["xdot"][vi], c_rows, metric, u_weight, pred=val_pred
                    )
                )
                objective = objective + c_w * entry["val_control_loss"]
        if not np.isfinite(train_loss):
            raise FloatingPointError(f"training diverged at epoch {epoch} (loss {train_loss})")
        history.append(entry)
        if objective < best[0]:
            best = (objective, {k: v.detach().clone() for k, v in model.state_dict().items()}, train_loss, entry)
        bar.set_postfix(train=f"{train_loss:.3g}", val=f"{val_loss:.3g}")
    model.load_state_dict(best[1])
    model, predict = model.double(), predict.double()  # the checkpoint is float64 whatever the training's type
    best = (best[0], {k: v.double() if v.is_floating_point() else v for k, v in best[1].items()}, best[2], best[3])
    t = {k: v.double() for k, v in t.items()}
    best_entry = best[3]
    extra, model_dict = {}, asdict(model_cfg)
    if K > 1 or normalize:
        # The checkpoint's network is the plain one the export reads: the members' mean as one wide
        # net, the normalization folded in. The weights as trained are kept for retraining.
        extra = {"train_state": best[1]}
        if K > 1:
            model = ensemble.merged()
        else:
            model = StructuredDynamics(*args[:-1]).double()
            model.load_state_dict(fold_normalization(best[1]))
        model_dict["hidden"] = list(model.hidden)
        best = (best[0], model.state_dict(), best[2], best[3])
    vi = torch.from_numpy(va[:2000]) if len(va) else torch.from_numpy(tr[:2000])
    jac_gap = relative_jacobian_gap(model, t["x"][vi], t["u"][vi])
    return {
        "state_dict": best[1],
        "nx": nx,
        "nu": nu,
        "model": model_dict,
        "train": asdict(train_cfg),
        **extra,
        # median ||df/dx - A||_F / ||df/dx||_F on (up to 2000) validation samples
        "jacobian_gap": jac_gap,
        "loss_weight": None if weight is None else weight.tolist(),  # the loss's per-entry weight
        "train_loss": best[2],
        "val_loss": best_entry["val_loss"],
        "history": history,
        "rollout_steps": H,
        "val_rollout_loss": best_entry.get("val_rollout_loss"),
        "val_objective": best[0],
        "samples": dataset.samples,
        "train_samples": int(len(tr)),
        "val_samples": int(len(va)),
    }


def retrain_state(checkpoint: dict) -> dict:
    """The weights to retrain ``checkpoint``'s model from: the members' or the normalized net's
    (``train_state``; ``ensemble_state`` in 0.5's caches) where the plain ``state_dict`` is their fold."""
    return checkpoint.get("train_state") or checkpoint.get("ensemble_state") or checkpoint["state_dict"]


def build_model(checkpoint: dict) -> StructuredDynamics:
    model = StructuredDynamics(
        checkpoint["nx"],
        checkpoint["nu"],
        tuple(checkpoint["model"]["hidden"]),
        checkpoint["model"]["activation"],
        checkpoint["model"].get("state_offset"),
        checkpoint["model"].get("control_affine", False),
        tuple(checkpoint["model"].get("wrap_indices", ())),
    ).double()
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    return model


def save_checkpoint(checkpoint: dict, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        torch.save(checkpoint, tmp)


def load_checkpoint(path: str | os.PathLike) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)
