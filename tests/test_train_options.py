"""Training options of the long chains: ``train.precision: float32`` (the fit in single
precision, the checkpoint in double) and the per-sample draw counts that
``data.aggregation.repeat`` gives the closed-loop samples."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from snocp.data.dataset import Dataset
from snocp.model import losses
from snocp.model import train as train_mod
from snocp.problem import ConfigError, ModelConfig, TrainConfig, load_problem
from snocp.runs.cache import hashes
from tests.conftest import euler_rollouts, small_arm_config, write_problem

DT = 0.05
A_TRUE = np.array([[0.0, 1.0], [-4.0, -0.4]])
B_TRUE = np.array([[0.0], [2.0]])
MODEL = ModelConfig(hidden=(16,), control_affine=True, state_offset=(0.0, 0.0))


def _data(field=lambda x, u: A_TRUE @ x + B_TRUE @ u, trajectories=20, steps=30, seed=0) -> Dataset:
    return euler_rollouts(field, 2, trajectories, steps, seed, DT)


def test_float32_training_fits_as_well_and_stores_a_float64_checkpoint():
    data = _data()
    cfg = TrainConfig(epochs=40, batch_size=32, lr=3e-3, val_fraction=0.25)
    double = train_mod.fit(data, MODEL, cfg, progress=False)
    single = train_mod.fit(data, MODEL, replace(cfg, precision="float32"), progress=False)
    assert all(v.dtype == torch.float64 for v in single["state_dict"].values() if v.is_floating_point())
    assert single["val_loss"] < 0.05 * double["history"][0]["val_loss"]  # it learned
    assert single["val_loss"] == pytest.approx(double["val_loss"], rel=0.3)  # and as far as float64 did
    model = train_mod.build_model(single)  # the export's path reads it
    x = torch.zeros(1, 2, dtype=torch.float64)
    assert model(x, torch.ones(1, 1, dtype=torch.float64)).dtype == torch.float64


def test_repeat_weights_the_samples_it_repeats():
    """Two halves of the data disagree (xdot = A x + B u, and 2 B u): the fit is a compromise, and
    drawing the second half 5 times per epoch (and counting it 5 times in the validation loss that
    picks the epoch kept) moves it towards the second half's B."""
    first = _data(trajectories=12, seed=1)
    second = _data(lambda x, u: A_TRUE @ x + 2 * B_TRUE @ u, trajectories=12, seed=2)
    data = Dataset(
        *(np.concatenate([getattr(first, k), getattr(second, k)]) for k in ("x", "u", "xdot")),
        np.concatenate([first.traj, second.traj + 12]),
        {"dt": DT},
    )
    cfg = TrainConfig(epochs=60, batch_size=32, lr=3e-3, val_fraction=0.25)
    ones = np.ones(data.samples, dtype=int)
    heavy = np.where(np.arange(data.samples) >= first.samples, 5, 1)

    def b_gain(**kw) -> float:
        """The fitted d xdot_2 / du over the data, in units of the first half's (2: the second's)."""
        model = train_mod.build_model(train_mod.fit(data, MODEL, cfg, progress=False, **kw))
        x, u = torch.from_numpy(data.x), torch.ones(data.samples, 1, dtype=torch.float64)
        with torch.no_grad():
            return float((model(x, u) - model(x, 0 * u))[:, 1].mean()) / B_TRUE[1, 0]

    plain = b_gain()
    assert b_gain(repeat=ones) == pytest.approx(plain)  # repeat 1 is the plain epoch
    weighted = b_gain(repeat=heavy)
    assert 1.2 < plain < 1.8  # the compromise
    assert weighted > plain + 0.2  # 5:1 pulls it to the second half


def test_precision_is_validated_and_hashed_only_when_set(tmp_path):
    cfg = small_arm_config()
    base = hashes(load_problem(write_problem(tmp_path / "a.yaml", cfg)))
    cfg["train"]["precision"] = "float64"
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == base
    cfg["train"]["precision"] = "float32"
    single = hashes(load_problem(write_problem(tmp_path / "c.yaml", cfg)))
    assert single["data"] == base["data"] and single["model"] != base["model"]
    cfg["train"]["precision"] = "half"
    with pytest.raises(ConfigError, match=r"train\.precision: expected one of float64, float32, got 'half'"):
        load_problem(write_problem(tmp_path / "d.yaml", cfg))


def test_lr_final_decays_the_rate_on_a_half_cosine():
    """train.lr_final: the first epoch at lr, the last at lr_final, falling in between; None and a
    one-epoch fit keep lr; a round's lower rate (data.aggregation.lr) decays to at most itself."""
    rates = [train_mod.epoch_lr(1e-3, 1e-5, e, 60) for e in range(60)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-5)
    assert all(a > b for a, b in zip(rates, rates[1:]))
    assert rates[30] == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5) * (1 + np.cos(np.pi * 30 / 59)))
    assert [train_mod.epoch_lr(1e-3, None, e, 60) for e in (0, 30, 59)] == [1e-3] * 3
    assert train_mod.epoch_lr(1e-3, 1e-5, 0, 1) == 1e-3
    assert train_mod.epoch_lr(1e-6, 1e-5, 9, 10) == pytest.approx(1e-6)


def test_lr_final_is_the_rate_adam_steps_with():
    """The fit records each epoch's rate, and the decayed fit ends where the constant one at the
    final rate would be stepping: a fit whose lr_final equals lr is the constant fit, bit for bit."""
    data = _data()
    cfg = TrainConfig(epochs=12, batch_size=32, lr=3e-3, val_fraction=0.25)
    constant = train_mod.fit(data, MODEL, cfg, progress=False)
    same = train_mod.fit(data, MODEL, replace(cfg, lr_final=3e-3), progress=False)
    decayed = train_mod.fit(data, MODEL, replace(cfg, lr_final=3e-5), progress=False)
    assert [h["lr"] for h in constant["history"]] == [3e-3] * 12
    assert all(torch.equal(a, b) for a, b in zip(constant["state_dict"].values(), same["state_dict"].values()))
    lrs = [h["lr"] for h in decayed["history"]]
    assert lrs[0] == pytest.approx(3e-3) and lrs[-1] == pytest.approx(3e-5)
    assert decayed["history"][0]["train_loss"] == constant["history"][0]["train_loss"]  # epoch 0 at lr
    assert decayed["history"][-1]["train_loss"] != constant["history"][-1]["train_loss"]


def test_lr_final_is_validated_and_hashed_only_when_set(tmp_path):
    cfg = small_arm_config()
    base = hashes(load_problem(write_problem(tmp_path / "a.yaml", cfg)))
    cfg["train"]["lr_final"] = None
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == base
    cfg["train"]["lr_final"] = 1e-5
    decayed = hashes(load_problem(write_problem(tmp_path / "c.yaml", cfg)))
    assert decayed["data"] == base["data"] and decayed["model"] != base["model"]
    cfg["train"]["lr_final"] = 10.0
    with pytest.raises(ConfigError, match=r"train\.lr_final: expected a number <= train\.lr"):
        load_problem(write_problem(tmp_path / "d.yaml", cfg))
    cfg["train"]["lr_final"] = 0.0
    with pytest.raises(ConfigError, match=r"train\.lr_final: expected a positive number, got 0"):
        load_problem(write_problem(tmp_path / "e.yaml", cfg))


def test_weight_decay_pulls_a_normalized_net_toward_its_least_squares_model():
    """train.weight_decay (AdamW): the net's weights shrink, and with model.normalize a zero net is
    the least-squares linear model, so the decayed model's A lies nearer to that start."""
    data = _data(lambda x, u: A_TRUE @ x + B_TRUE @ u + 0.5 * np.sin(3 * x[:1]) * np.array([0.0, 1.0]))
    model_cfg = replace(MODEL, normalize=True)
    cfg = TrainConfig(epochs=15, batch_size=32, lr=3e-3, val_fraction=0.25)
    plain = train_mod.fit(data, model_cfg, cfg, progress=False)
    decayed = train_mod.fit(data, model_cfg, replace(cfg, weight_decay=50.0), progress=False)

    def net_norm(ckpt) -> float:
        return float(sum(v.norm() ** 2 for k, v in ckpt["train_state"].items() if k.endswith("weight")) ** 0.5)

    def gap_to_start(ckpt) -> float:
        """mean |A - A_shift|: how far the learned A is from the least-squares A, over the data."""
        st = ckpt["train_state"]
        model = train_mod.build_model(ckpt)
        x = torch.from_numpy(data.x[:200])
        with torch.no_grad():
            A = model.AB(x, torch.zeros(200, 1, dtype=torch.float64))[0]
        return float((A - st["A_shift"].reshape(2, 2)).abs().mean())

    assert net_norm(decayed) < 0.5 * net_norm(plain)
    assert gap_to_start(decayed) < 0.5 * gap_to_start(plain)


def test_weight_decay_is_validated_and_hashed_only_when_set(tmp_path):
    cfg = small_arm_config()
    base = hashes(load_problem(write_problem(tmp_path / "a.yaml", cfg)))
    cfg["train"]["weight_decay"] = 0.0
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == base
    cfg["train"]["weight_decay"] = 0.01
    assert hashes(load_problem(write_problem(tmp_path / "c.yaml", cfg)))["model"] != base["model"]
    cfg["train"]["weight_decay"] = -1.0
    with pytest.raises(ConfigError, match=r"train\.weight_decay: expected a number >= 0.0, got -1.0"):
        load_problem(write_problem(tmp_path / "d.yaml", cfg))


def _two_controls_data(seed: int = 0) -> Dataset:
    """Rollouts of xdot = -0.5 x + B u with two controls and a weak direction of B (sigma_min 0.025)."""
    B = np.array([[1.0, 1.0], [1.0, 1.05]])
    rng = np.random.default_rng(seed)
    xs, us, xdots, trajs = [], [], [], []
    for i in range(10):
        x = rng.uniform(-1, 1, 2)
        for _ in range(30):
            u = rng.uniform(-1, 1, 2)
            xdot = -0.5 * x + B @ u
            xs.append(x), us.append(u), xdots.append(xdot), trajs.append(i)
            x = x + DT * xdot
    return Dataset(np.array(xs), np.array(us), np.array(xdots), np.array(trajs), {"dt": DT}), B


def test_the_control_metric_is_the_least_squares_models_inverse_B():
    data, B = _two_controls_data()
    t = {k: torch.from_numpy(getattr(data, k)) for k in ("x", "u", "xdot")}
    W = losses.control_metric(t["x"], t["u"], t["xdot"], t["x"], (0, 1))
    np.testing.assert_allclose(W.numpy(), np.linalg.inv(B), atol=1e-8)  # exact data: B_0 = B
    with pytest.raises(ValueError, match=r"control_loss_rows: the least-squares B has no inverse on the rows \[0, 0\]"):
        losses.control_metric(t["x"], t["u"], t["xdot"], t["x"], (0, 0))


def test_the_control_loss_counts_an_error_by_the_control_it_would_take():
    """An xdot error along B's weak direction costs (sigma_max / sigma_min)^2 times what the same
    error along its strong direction costs; the one-step loss counts both alike."""
    data, B = _two_controls_data()
    x, u = torch.from_numpy(data.x[:50]), torch.from_numpy(data.u[:50])
    xdot = -0.5 * x + u @ torch.from_numpy(B).T
    Uo, s, _ = np.linalg.svd(B)
    metric, u_weight = torch.from_numpy(np.linalg.inv(B)), torch.ones(2, dtype=torch.float64)
    results = {}
    for name, d in (("strong", Uo[:, 0]), ("weak", Uo[:, 1])):
        model = lambda x_, u_, d=d: xdot + 0.01 * torch.from_numpy(d)  # f = the truth + an error along d
        results[name] = (
            float(losses.control_loss(model, x, u, xdot, (0, 1), metric, u_weight)),
            float(losses.loss_fn(model, x, u, xdot)),
        )
    assert results["weak"][1] == pytest.approx(results["strong"][1])
    assert results["weak"][0] / results["strong"][0] == pytest.approx((s[0] / s[1]) ** 2, rel=1e-9)
    assert (s[0] / s[1]) ** 2 > 1e3


def test_a_fit_with_the_control_loss_reports_it_and_keeps_the_one_step_loss_as_val_loss():
    data, _ = _two_controls_data()
    model_cfg = ModelConfig(hidden=(8,), control_affine=True, state_offset=(0.0, 0.0))
    cfg = TrainConfig(
        epochs=3, batch_size=32, lr=3e-3, val_fraction=0.25, control_loss_weight=0.01, control_loss_rows=(0, 1)
    )
    ckpt = train_mod.fit(data, model_cfg, cfg, progress=False)
    last = ckpt["history"][-1]
    assert last["val_control_loss"] > 0.0 and np.isfinite(last["val_control_loss"])
    best = min(ckpt["history"], key=lambda e: e["val_loss"] + 0.01 * e["val_control_loss"])
    assert ckpt["val_loss"] == pytest.approx(best["val_loss"])  # the epoch kept is the objective's best


def test_the_control_loss_is_validated_and_hashed_only_when_set(tmp_path):
    cfg = small_arm_config()
    base = hashes(load_problem(write_problem(tmp_path / "a.yaml", cfg)))
    cfg["train"]["control_loss_weight"] = 0.0
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == base
    cfg["train"]["control_loss_weight"] = 0.01
    with pytest.raises(
        ConfigError,
        match=r"train\.control_loss_rows: expected 2 state indices \(one xdot row per "
        r"control\) with control_loss_weight > 0, got none",
    ):
        load_problem(write_problem(tmp_path / "c.yaml", cfg))
    cfg["train"]["control_loss_rows"] = [1, 3]
    assert hashes(load_problem(write_problem(tmp_path / "d.yaml", cfg)))["model"] != base["model"]
    cfg["train"]["control_loss_rows"] = [1, 9]
    with pytest.raises(ConfigError, match=r"train\.control_loss_rows: expected state indices in 0\.\.3, got 9"):
        load_problem(write_problem(tmp_path / "e.yaml", cfg))
