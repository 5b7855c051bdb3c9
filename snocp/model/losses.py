"""The training losses of the structured model: the one-step loss on xdot, the multi-step
rollout loss over the horizon, the Jacobian-consistency and control terms, and their weights."""

from __future__ import annotations

import numpy as np
import torch

from snocp.data.dataset import Dataset
from snocp.model.net import StructuredDynamics, linear_normalization
from snocp.problem import TrainConfig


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


def loss_weight(dataset: Dataset, train_idx: np.ndarray, train_cfg: TrainConfig) -> torch.Tensor | None:
    """The per-entry weight of the loss: 1 / std of each xdot entry on the training half with
    ``normalize_loss`` (entries differ in scale by orders of magnitude: angle rates ~1,
    accelerations ~30, and unweighted the small ones are left unfit), else None."""
    if not train_cfg.normalize_loss:
        return None
    return 1.0 / torch.from_numpy(dataset.xdot[train_idx]).double().std(dim=0).clamp_min(1e-8)
