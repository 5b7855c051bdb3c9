"""The multi-step (rollout) prediction loss, ``train.rollout_steps``: windows follow one
trajectory's Euler chain and never cross into the next, H = 1 is the one-step loss, the true
dynamics have no rollout loss, a fit with H > 1 descends the H-step loss and keeps the epoch of the
lowest validation objective, and the fields are validated and hashed only when set."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from snocp.data.dataset import Dataset
from snocp.model import losses
from snocp.model import train as train_mod
from snocp.problem import ConfigError, ModelConfig, TrainConfig, load_problem
from snocp.runs.aggregate import concat, round_hashes
from snocp.runs.cache import hashes
from tests.conftest import euler_rollouts, small_arm_config, write_problem

DT = 0.05
A_TRUE = np.array([[0.0, 1.0], [-4.0, -0.4]])  # a lightly damped oscillator
B_TRUE = np.array([[0.0], [2.0]])


def _linear_data(trajectories: int = 24, steps: int = 40, seed: int = 0) -> Dataset:
    """Euler rollouts of x' = A x + B u under random controls; every trajectory starts elsewhere,
    so a window that crossed a boundary would see a jump."""
    return euler_rollouts(lambda x, u: A_TRUE @ x + B_TRUE @ u, 2, trajectories, steps, seed, DT)


class _True(nn.Module):
    def forward(self, x, u):
        return x @ torch.from_numpy(A_TRUE).T + u @ torch.from_numpy(B_TRUE).T


def _tensors(data: Dataset) -> dict:
    return {k: torch.from_numpy(np.ascontiguousarray(getattr(data, k))).double() for k in ("x", "u", "xdot")}


def test_windows_follow_one_trajectory_and_the_true_model_has_no_rollout_loss():
    data = _linear_data(trajectories=3, steps=10)
    assert losses.dataset_dt(Dataset(data.x, data.u, data.xdot, data.traj, {})) == pytest.approx(DT)
    succ = losses.successors(data, DT)
    assert (succ >= 0).sum() == 3 * 9  # every step but each trajectory's last
    starts, win = losses.window_index(succ, np.arange(data.samples), 4)
    assert len(starts) == 3 * 7 and win.shape == (21, 4)
    assert np.all(data.traj[win] == data.traj[win[:, :1]])  # never across a trajectory boundary
    t = _tensors(data)
    assert float(losses.rollout_loss(_True(), torch.from_numpy(win), t, DT)) < 1e-20
    # a window across the boundary would cost: the next trajectory's start is not the Euler step
    crossing = torch.tensor([[8, 9, 10, 11]])
    assert float(losses.rollout_loss(_True(), crossing, t, DT)) > 1e-2


def test_one_step_is_the_fit_loss_and_h_steps_are_euler_steps_of_the_model():
    data = _linear_data(trajectories=4, steps=20)
    torch.manual_seed(0)
    model = train_mod.StructuredDynamics(2, 1, (8,), control_affine=True).double()
    t = _tensors(data)
    w = torch.tensor([1.0, 0.5], dtype=torch.float64)
    _, win1 = losses.window_index(losses.successors(data, DT), np.arange(data.samples), 1)
    with torch.no_grad():
        assert float(losses.rollout_loss(model, torch.from_numpy(win1), t, DT, w)) == pytest.approx(
            float(losses.loss_fn(model, t["x"], t["u"], t["xdot"], w)), rel=1e-12
        )
        # H = 3 by hand: Euler steps of the model from the window's first state, each k-step
        # error divided by k dt (the mean xdot error over the k steps)
        _, win3 = losses.window_index(losses.successors(data, DT), np.arange(data.samples), 3)
        got = float(losses.rollout_loss(model, torch.from_numpy(win3), t, DT, w))
        xh, want = t["x"][win3[:, 0]], 0.0
        for k in range(3):
            i = win3[:, k]
            xh = xh + DT * model(xh, t["u"][i])
            err = (xh - (t["x"][i] + DT * t["xdot"][i])) / ((k + 1) * DT) * w  # the recorded next state
            want += 0.5 * float((err**2).sum(dim=1).mean()) / 3
    assert got == pytest.approx(want, rel=1e-10)


def test_training_with_rollout_steps_lowers_the_rollout_loss():
    """From a one-step fit, a fit with rollout_steps H = 8 descends the 8-step loss (its
    objective), and keeps the epoch with the lowest validation one-step + rollout loss."""
    data = _linear_data(seed=0)
    model_cfg = ModelConfig(hidden=(16,), activation="tanh", control_affine=True)
    one = train_mod.fit(
        data, model_cfg, TrainConfig(epochs=8, batch_size=64, lr=3e-3, normalize_loss=True), progress=False
    )
    assert one["rollout_steps"] == 1 and one["val_rollout_loss"] is None
    assert "val_rollout_loss" not in one["history"][-1]
    H = 8
    multi = train_mod.fit(
        data,
        model_cfg,
        TrainConfig(epochs=8, batch_size=64, lr=1e-3, normalize_loss=True, rollout_steps=H, rollout_weight=2.0),
        progress=False,
        init_state=one["state_dict"],
    )
    assert multi["rollout_steps"] == H
    t = _tensors(data)
    _, va = train_mod.split(data, 0.5, 0)
    _, win = losses.window_index(losses.successors(data, DT), va, H)
    w = torch.tensor(one["loss_weight"], dtype=torch.float64)
    with torch.no_grad():
        before = float(losses.rollout_loss(train_mod.build_model(one), torch.from_numpy(win), t, DT, w))
        after = float(losses.rollout_loss(train_mod.build_model(multi), torch.from_numpy(win), t, DT, w))
    assert multi["val_rollout_loss"] == pytest.approx(after, rel=1e-9)
    assert after < 0.7 * before, (before, after)
    best = min(multi["history"], key=lambda e: e["val_loss"] + 2.0 * e["val_rollout_loss"])
    assert multi["val_loss"] == best["val_loss"]
    assert multi["val_objective"] == pytest.approx(best["val_loss"] + 2.0 * best["val_rollout_loss"])


def test_aggregated_data_keeps_its_step():
    a, b = _linear_data(trajectories=2, steps=5), _linear_data(trajectories=2, steps=5, seed=1)
    b.meta = {}
    assert concat([a, b]).meta["dt"] == DT


def test_fields_are_validated_and_hashed_only_when_set(tmp_path):
    base = small_arm_config()
    plain = load_problem(write_problem(tmp_path / "a.yaml", base))
    assert plain.train.rollout_steps == 1 and plain.train.rollout_weight == 1.0
    same = small_arm_config()
    same["train"].update(rollout_steps=1, rollout_weight=1.0)
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", same))) == hashes(plain)
    on = small_arm_config()
    on["train"]["rollout_steps"] = 10
    assert hashes(load_problem(write_problem(tmp_path / "c.yaml", on)))["model"] != hashes(plain)["model"]
    for key, bad in (("rollout_steps", 0), ("rollout_steps", 2.5), ("rollout_weight", -1.0)):
        cfg = small_arm_config()
        cfg["train"][key] = bad
        with pytest.raises(ConfigError, match=f"train.{key}"):
            load_problem(write_problem(tmp_path / "bad.yaml", cfg))
    # data.aggregation.rollout_steps: the rounds' own (the first model is shared), validated
    agg = small_arm_config()
    agg["data"]["aggregation"] = {"rounds": 2, "episodes": 1, "seed": 100}
    p0 = load_problem(write_problem(tmp_path / "d.yaml", agg))
    agg["data"]["aggregation"]["rollout_steps"] = 10
    p1 = load_problem(write_problem(tmp_path / "e.yaml", agg))
    assert p1.data.aggregation.rollout_steps == 10 and p0.data.aggregation.rollout_steps is None
    assert hashes(p1) == hashes(p0) == hashes(plain)
    h = hashes(p0)["model"]
    assert round_hashes(p1, h) != round_hashes(p0, h)
    agg["data"]["aggregation"]["rollout_steps"] = 0
    with pytest.raises(ConfigError, match="aggregation.rollout_steps"):
        load_problem(write_problem(tmp_path / "f.yaml", agg))


def test_separately_trained_nets_average_into_one_structured_net():
    """snocp.model.net.average_state_dicts (train.members' mean, snocp.model.members, and the ensemble's merge):
    K nets of one shape, each from its own initialisation, become one net K times as wide whose
    A, B and f are the members' mean."""
    from snocp.model.net import StructuredDynamics, average_state_dicts

    for affine, hidden in ((True, (6, 5)), (False, (4,)), (True, ())):
        nets = []
        for seed in range(3):
            torch.manual_seed(seed)
            nets.append(StructuredDynamics(2, 1, hidden, "tanh", (0.2, -0.1), affine, (0,)).double())
        wide = StructuredDynamics(2, 1, tuple(3 * h for h in hidden), "tanh", (0.2, -0.1), affine, (0,)).double()
        wide.load_state_dict(average_state_dicts([n.state_dict() for n in nets]))
        x, u = 3 * torch.randn(9, 2, dtype=torch.float64), torch.randn(9, 1, dtype=torch.float64)
        with torch.no_grad():
            assert torch.allclose(wide(x, u), sum(n(x, u) for n in nets) / 3, atol=1e-12)
            for k, part in enumerate(wide.AB(x, u)):
                assert torch.allclose(part, sum(n.AB(x, u)[k] for n in nets) / 3, atol=1e-12)
            assert not torch.allclose(nets[0](x, u), nets[1](x, u))


def test_an_ensemble_is_one_structured_net_of_the_members_mean(tmp_path):
    """model.ensemble K: K members with their own losses; the checkpoint's network is their mean
    written as one StructuredDynamics K times as wide (so the export reads it as any other), and
    retraining starts from the members."""
    from snocp.model import export
    from snocp.model.net import EnsembleDynamics, EnsembleMean

    torch.manual_seed(0)
    for affine, hidden in ((True, (6, 5)), (False, (4,)), (True, (3, 4, 5))):
        ens = EnsembleDynamics(3, 2, 1, hidden, "tanh", (0.2, -0.1), affine, (0,)).double()
        x, u = 3 * torch.randn(9, 2, dtype=torch.float64), torch.randn(9, 1, dtype=torch.float64)
        wide, mean = ens.merged(), EnsembleMean(ens)
        assert wide.hidden == tuple(3 * h for h in hidden)
        with torch.no_grad():
            assert torch.allclose(wide(x, u), mean(x, u), atol=1e-12)
            for a, b in zip(wide.AB(x, u), mean.AB(x, u)):
                assert torch.allclose(a, b, atol=1e-12)
            members = ens(x, u)
            assert members.shape == (3, 9, 2) and torch.allclose(members.mean(0), mean(x, u))
            assert not torch.allclose(members[0], members[1])  # own initialisations
    data = _linear_data(trajectories=12, steps=30)
    cfg = ModelConfig(hidden=(8,), activation="tanh", control_affine=True, ensemble=3)
    ck = train_mod.fit(
        data, cfg, TrainConfig(epochs=3, batch_size=64, normalize_loss=True, rollout_steps=4), progress=False
    )
    assert ck["model"]["hidden"] == [24] and ck["model"]["ensemble"] == 3
    net = train_mod.build_model(ck)
    t = _tensors(data)
    w = torch.tensor(ck["loss_weight"], dtype=torch.float64)
    _, va = train_mod.split(data, 0.5, 0)
    with torch.no_grad():
        assert float(losses.loss_fn(net, t["x"][va], t["u"][va], t["xdot"][va], w)) == pytest.approx(ck["val_loss"])
    weights = export.weights_from_checkpoint(ck)
    assert weights.A_layers[0][0].shape == (24, 2)
    again = train_mod.fit(
        data,
        cfg,
        TrainConfig(epochs=1, batch_size=64, normalize_loss=True),
        progress=False,
        init_state=ck["train_state"],
    )
    assert again["model"]["hidden"] == [24]
    with pytest.raises(ValueError, match="members"):
        train_mod.fit(data, cfg, TrainConfig(epochs=1), progress=False, init_state=ck["state_dict"])
    # the field: validated, in the model's hash only when set
    base = load_problem(write_problem(tmp_path / "a.yaml", small_arm_config()))
    one = small_arm_config()
    one["model"]["ensemble"] = 1
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", one))) == hashes(base)
    one["model"]["ensemble"] = 4
    p = load_problem(write_problem(tmp_path / "c.yaml", one))
    assert p.model.ensemble == 4 and hashes(p)["model"] != hashes(base)["model"]
    one["model"]["ensemble"] = 0
    with pytest.raises(ConfigError, match="model.ensemble"):
        load_problem(write_problem(tmp_path / "d.yaml", one))
