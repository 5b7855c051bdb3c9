"""Fitting the structured network: loss 1/2 ||f(x, u) - xdot||^2, Adam, a train/validation split.

The split is by trajectory (whole rollouts go to one side), so the validation loss measures
prediction on unseen rollouts rather than on neighbours of training samples. The checkpoint
keeps the weights with the lowest validation loss, the loss history, and the config that made it.

``train.device`` says where the fit runs (``train_device``). What fixes the fit is drawn and
computed on the CPU whatever the device: the split, the initial weights, the batches' order
(a CPU generator), the normalization and the control loss's metric; then the network and the data
move to the device for the epochs, and the checkpoint is the CPU's in float64. On the CPU nothing
moves (the same operations as before the option existed); a GPU fit agrees with a CPU one only
to within the rounding of its kernels.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from snocp.data.dataset import Dataset
from snocp.model.losses import (
    JACOBIAN_BATCH,
    control_loss,
    control_metric,
    dataset_dt,
    jacobian_loss,
    loss_fn,
    loss_weight,
    relative_jacobian_gap,
    rollout_loss,
    successors,
    window_index,
)
from snocp.model.net import EnsembleDynamics, EnsembleMean, StructuredDynamics, fold_normalization, linear_normalization
from snocp.problem import ModelConfig, TrainConfig
from snocp.util.artifacts import atomic_path
from snocp.util.progress import bar as progress_bar

DTYPES = {"float64": torch.float64, "float32": torch.float32}  # train.precision


def train_device(name: str) -> torch.device:
    """``train.device`` as torch's device: ``auto`` a GPU when torch finds one (the current CUDA
    device), else the CPU; ``cuda`` the current CUDA device; ``cpu``, ``cuda:N`` themselves. A GPU
    asked for where there is none is a ValueError (the problem's loader says so first)."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"train.device: {name} asked for, but torch finds no CUDA device here")
        if device.index is None:
            device = torch.device("cuda", torch.cuda.current_device())
    return device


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


@dataclass
class _Net:
    """``fit``'s network: the module trained, the one judged, and what rebuilt them."""

    args: tuple  # StructuredDynamics' positional arguments (normalize last)
    ensemble: EnsembleDynamics | None  # the members when model.ensemble > 1
    model: torch.nn.Module  # trained: each member's loss
    predict: torch.nn.Module  # judged: the members' mean (the model itself without an ensemble)


@dataclass
class _Terms:
    """What every batch and validation of ``fit`` reads: the tensors and the loss terms' settings."""

    cfg: TrainConfig
    t: dict  # "x", "u", "xdot" of every sample, in the training's type
    weight: torch.Tensor | None  # the per-entry loss weight (``loss_weight``)
    va: np.ndarray  # the validation samples
    va_drawn: np.ndarray  # the same, each repeated as the epoch draws it
    H: int  # the rollout steps
    metric: torch.Tensor | None = None  # the control loss's (``control_metric``)
    u_weight: torch.Tensor | None = None  # 1 / each control's spread
    dt: float = 0.0  # the data's Euler step (with H > 1)
    succ: np.ndarray | None = None  # ``successors`` (with H > 1)
    has_window: np.ndarray | None = None  # the samples that start a window of H transitions
    val_windows: torch.Tensor | None = None  # the validation windows of H transitions
    device: torch.device = torch.device("cpu")  # where the network and the tensors are (train.device)


@dataclass
class _Best:
    """The epoch kept so far: its validation objective, weights, training loss and history entry."""

    objective: float = float("inf")
    state: dict | None = None
    train_loss: float = 0.0
    entry: dict = field(default_factory=dict)


def _make_net(nx: int, nu: int, model_cfg: ModelConfig, dtype: torch.dtype, init_state: dict | None) -> _Net:
    """The fresh network ``fit`` trains (an ensemble with model.ensemble > 1); checks ``init_state`` fits it."""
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
    if int(model_cfg.ensemble) > 1:
        ensemble = EnsembleDynamics(int(model_cfg.ensemble), *args).to(dtype)
        if init_state is not None:
            if not any(k.startswith("A_net.weights.") for k in init_state):
                raise ValueError(
                    "model.ensemble: retraining needs the members' weights (a checkpoint's "
                    "'train_state'), not the merged network's"
                )
        # trained: each member's loss; judged: their mean
        net = _Net(args, ensemble, ensemble, EnsembleMean(ensemble))
    else:
        model = StructuredDynamics(*args).to(dtype)
        net = _Net(args, None, model, model)
    if normalize and init_state is not None and "in_scale" not in init_state:
        raise ValueError("model.normalize: retraining needs the normalized weights (a checkpoint's 'train_state')")
    return net


def _init_weights(
    model: torch.nn.Module, t: dict, tr: np.ndarray, model_cfg: ModelConfig, init_state: dict | None
) -> None:
    """Load ``init_state``, or with model.normalize set the normalization from the training half."""
    if init_state is not None:  # retraining keeps the first model's normalization (it is in the state)
        model.load_state_dict(init_state)
    elif model_cfg.normalize:  # from the training half only, as the loss weight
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


def _control_terms(terms: _Terms, model: torch.nn.Module, tr: np.ndarray, dtype: torch.dtype) -> None:
    """With train.control_loss_weight, the control loss's metric and weights from the training half."""
    if terms.cfg.control_loss_weight > 0:  # from the training half, as the loss weight
        t, ti = terms.t, torch.from_numpy(tr)
        xt = t["x"][ti].double()
        terms.metric = control_metric(
            xt,
            t["u"][ti].double(),
            t["xdot"][ti].double(),
            StructuredDynamics.offset_error(model, xt).double(),
            terms.cfg.control_loss_rows,
        ).to(dtype)
        terms.u_weight = (1.0 / t["u"][ti].std(dim=0).clamp_min(1e-8)).to(dtype)


def _rollout_terms(terms: _Terms, dataset: Dataset) -> None:
    """With H > 1 rollout steps, the data's step, its chains and the windows of H transitions."""
    H = terms.H
    if H > 1:
        terms.dt = dataset_dt(dataset)
        terms.succ = successors(dataset, terms.dt)
        terms.has_window = np.zeros(dataset.samples, dtype=bool)
        terms.has_window[window_index(terms.succ, np.arange(dataset.samples), H)[0]] = True
        _, val_windows = window_index(terms.succ, terms.va_drawn, H)
        terms.val_windows = torch.from_numpy(val_windows)


def _to_device(terms: _Terms, net: _Net, device: torch.device) -> None:
    """The network and every tensor the epochs read moved to ``device`` (on the CPU nothing moves).
    The optimizer is made after, on the moved parameters."""
    terms.device = device
    net.model.to(device)  # the judged net (the members' mean) holds the same parameters
    terms.t = {k: v.to(device) for k, v in terms.t.items()}
    for name in ("weight", "metric", "u_weight", "val_windows"):
        if getattr(terms, name) is not None:
            setattr(terms, name, getattr(terms, name).to(device))


def _batch_loss(terms: _Terms, net: _Net, idx: torch.Tensor, batch: int) -> torch.Tensor:
    """The training loss of the samples ``idx``, the ``batch``-th of its epoch: every term switched on."""
    cfg, t, weight, model, H = terms.cfg, terms.t, terms.weight, net.model, terms.H
    i = idx.to(terms.device)  # the rows on the training's device; idx stays on the CPU (numpy reads it)
    xb, ub, xdb = t["x"][i], t["u"][i], t["xdot"][i]
    pred = model(xb, ub)
    loss = loss_fn(model, xb, ub, xdb, weight, pred=pred)
    if cfg.jacobian_weight > 0:
        j = i[:JACOBIAN_BATCH]  # the batch's first samples: the Jacobian costs nx + nu passes each
        loss = loss + cfg.jacobian_weight * jacobian_loss(net.predict, t["x"][j], t["u"][j], weight)
    if cfg.control_loss_weight > 0:
        c_w, c_rows = cfg.control_loss_weight, cfg.control_loss_rows
        loss = loss + c_w * control_loss(model, xb, ub, xdb, c_rows, terms.metric, terms.u_weight, pred=pred)
    if H > 1 and batch % H == 0:
        s0 = idx[torch.from_numpy(terms.has_window[idx.numpy()])]
        if len(s0):
            _, w = window_index(terms.succ, s0.numpy(), H)
            windows = torch.from_numpy(w).to(terms.device)
            loss = loss + cfg.rollout_weight * rollout_loss(model, windows, t, terms.dt, weight)
    return loss


def _train_epoch(terms: _Terms, net: _Net, opt: torch.optim.Optimizer, perm: torch.Tensor) -> float:
    """One pass over the samples ``perm`` in batches, one optimizer step each; the mean loss."""
    net.model.train()
    total, size = 0.0, terms.cfg.batch_size
    for start in range(0, len(perm), size):
        idx = perm[start : start + size]
        loss = _batch_loss(terms, net, idx, start // size)
        opt.zero_grad()
        loss.backward()
        opt.step()
        total += loss.item() * len(idx)
    return total / max(1, len(perm))


def _validate(terms: _Terms, net: _Net, epoch: int, train_loss: float, lr: float) -> tuple[dict, float]:
    """The epoch's history entry (its validation losses) and the objective the checkpoint minimises."""
    cfg, t, weight, predict, va = terms.cfg, terms.t, terms.weight, net.predict, terms.va
    net.model.eval()
    with torch.no_grad():
        vi = torch.from_numpy(terms.va_drawn).to(terms.device)
        val_pred = predict(t["x"][vi], t["u"][vi])
        val_loss = (
            float(loss_fn(predict, t["x"][vi], t["u"][vi], t["xdot"][vi], weight, pred=val_pred))
            if len(va)
            else train_loss
        )
        entry = {"epoch": epoch, "train_loss": train_loss, "val_loss": val_loss, "lr": lr}
        objective = val_loss
        if terms.H > 1 and len(terms.val_windows):
            entry["val_rollout_loss"] = float(rollout_loss(predict, terms.val_windows, t, terms.dt, weight))
            objective = val_loss + cfg.rollout_weight * entry["val_rollout_loss"]
        c_w = cfg.control_loss_weight
        if c_w > 0 and len(va):
            entry["val_control_loss"] = float(
                control_loss(
                    predict,
                    t["x"][vi],
                    t["u"][vi],
                    t["xdot"][vi],
                    cfg.control_loss_rows,
                    terms.metric,
                    terms.u_weight,
                    pred=val_pred,
                )
            )
            objective = objective + c_w * entry["val_control_loss"]
    return entry, objective


def _optimizer(model: torch.nn.Module, lr: float, decay: float) -> torch.optim.Optimizer:
    """AdamW with train.weight_decay > 0, else Adam."""
    return (
        torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=decay)
        if decay > 0
        else torch.optim.Adam(model.parameters(), lr=lr)
    )


def _checkpoint(
    dataset: Dataset,
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    net: _Net,
    terms: _Terms,
    best: _Best,
    history: list,
    tr: np.ndarray,
) -> dict:
    """``fit``'s checkpoint of the best epoch, in float64 on the CPU: the plain net the export reads,
    the losses, and the device that trained it (``device``, in no hash)."""
    # the checkpoint is the CPU's whatever device trained it (on the CPU nothing moves), and float64
    # whatever the training's type: the same checkpoint and export for every device
    model = net.model.to("cpu")
    best_state = {k: v.cpu() for k, v in best.state.items()}
    model.load_state_dict(best_state)
    model = model.double()
    net.predict.double()
    state = {k: v.double() if v.is_floating_point() else v for k, v in best_state.items()}
    t = {k: v.cpu().double() for k, v in terms.t.items()}
    extra, model_dict = {}, asdict(model_cfg)
    if net.ensemble is not None or model_cfg.normalize:
        # The checkpoint's network is the plain one the export reads: the members' mean as one wide
        # net, the normalization folded in. The weights as trained are kept for retraining.
        extra = {"train_state": state}
        if net.ensemble is not None:
            model = net.ensemble.merged()
        else:
            model = StructuredDynamics(*net.args[:-1]).double()
            model.load_state_dict(fold_normalization(state))
        model_dict["hidden"] = list(model.hidden)
        state = model.state_dict()
    va, weight = terms.va, terms.weight
    vi = torch.from_numpy(va[:2000]) if len(va) else torch.from_numpy(tr[:2000])
    jac_gap = relative_jacobian_gap(model, t["x"][vi], t["u"][vi])
    return {
        "state_dict": state,
        "nx": dataset.x.shape[1],
        "nu": dataset.u.shape[1],
        "model": model_dict,
        "train": asdict(train_cfg),
        **extra,
        # median ||df/dx - A||_F / ||df/dx||_F on (up to 2000) validation samples
        "jacobian_gap": jac_gap,
        "loss_weight": None if weight is None else weight.tolist(),  # the loss's per-entry weight
        "train_loss": best.train_loss,
        "val_loss": best.entry["val_loss"],
        "history": history,
        "rollout_steps": terms.H,
        "val_rollout_loss": best.entry.get("val_rollout_loss"),
        "val_objective": best.objective,
        "samples": dataset.samples,
        "train_samples": int(len(tr)),
        "val_samples": int(len(va)),
        "device": str(terms.device),  # where it was trained ("cpu", "cuda:0"): a record, in no hash
    }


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
    net = _make_net(dataset.x.shape[1], dataset.u.shape[1], model_cfg, dtype, init_state)
    tr, va = split(dataset, train_cfg.val_fraction, train_cfg.seed)
    # With repeat, the validation loss counts each sample as often as the epoch draws it, so the
    # epoch kept is the best one of the objective trained (not of the unweighted mix)
    va_drawn = _drawn(va, repeat)
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(dataset, k))).to(dtype) for k in ("x", "u", "xdot")}
    _init_weights(net.model, t, tr, model_cfg, init_state)
    weight = loss_weight(dataset, tr, train_cfg)
    weight = None if weight is None else weight.to(dtype)
    terms = _Terms(train_cfg, t, weight, va, va_drawn, int(rollout_steps or train_cfg.rollout_steps))
    _control_terms(terms, net.model, tr, dtype)
    _rollout_terms(terms, dataset)
    _to_device(terms, net, train_device(train_cfg.device))  # what fixes the fit was made on the CPU
    drawn = _drawn(tr, repeat)
    lr0, n_epochs = lr or train_cfg.lr, epochs or train_cfg.epochs
    opt = _optimizer(net.model, lr0, train_cfg.weight_decay)
    gen = torch.Generator().manual_seed(train_cfg.seed)
    history, best = [], _Best()
    bar = progress_bar(range(n_epochs), desc=label, unit="epoch", enabled=progress)
    for epoch in bar:
        for group in opt.param_groups:
            group["lr"] = epoch_lr(lr0, train_cfg.lr_final, epoch, n_epochs)
        perm = torch.from_numpy(drawn)[torch.randperm(len(drawn), generator=gen)]
        train_loss = _train_epoch(terms, net, opt, perm)
        entry, objective = _validate(terms, net, epoch, train_loss, opt.param_groups[0]["lr"])
        if not np.isfinite(train_loss):
            raise FloatingPointError(f"training diverged at epoch {epoch} (loss {train_loss})")
        history.append(entry)
        if objective < best.objective:
            best = _Best(
                objective, {k: v.detach().clone() for k, v in net.model.state_dict().items()}, train_loss, entry
            )
        bar.set_postfix(train=f"{train_loss:.3g}", val=f"{entry['val_loss']:.3g}")
    return _checkpoint(dataset, model_cfg, train_cfg, net, terms, best, history, tr)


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
