"""model.normalize: the subnets learn A, B around the least-squares linear model on standardized
inputs; the checkpoint holds the plain net it folds into (what the export reads), and retraining
starts from the normalized one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from snocp.data.dataset import Dataset
from snocp.model import export, losses
from snocp.model import train as train_mod
from snocp.model.net import EnsembleDynamics, StructuredDynamics, fold_normalization, linear_normalization
from snocp.problem import ConfigError, ModelConfig, TrainConfig, load_problem
from snocp.runs.cache import hashes
from tests.conftest import euler_rollouts, small_arm_config, write_problem

DT = 0.05
SCALES = np.array([1.0, 300.0])  # rows of very different size: a rate ~1 and an acceleration ~100s


def _data(trajectories: int = 16, steps: int = 30, seed: int = 0) -> Dataset:
    """Euler rollouts of a damped pendulum whose speed is recorded in units 300 times smaller,
    x = (theta, 300 omega): the second row of xdot is ~300 times the first."""
    k = SCALES[1]

    def field(x, u):
        theta, omega = x[0], x[1] / k
        return np.array([omega, k * (-np.sin(theta) - 0.3 * omega + (1 + 0.5 * np.cos(theta)) * u[0])])

    return euler_rollouts(field, 2, trajectories, steps, seed, DT)


@pytest.mark.parametrize("affine, hidden", [(True, (16, 16)), (False, (8,)), (True, ())])
def test_the_folded_net_has_the_normalized_nets_A_and_B(affine, hidden):
    torch.manual_seed(0)
    x, u = 3 * torch.randn(50, 3, dtype=torch.float64), 20 * torch.randn(50, 2, dtype=torch.float64)
    xdot = torch.randn(50, 3, dtype=torch.float64) * torch.tensor([1.0, 50.0, 0.01], dtype=torch.float64)
    m = StructuredDynamics(3, 2, hidden, "tanh", (0.1, -0.2, 0.0), affine, (0,), normalize=True).double()
    stats = linear_normalization(x, u, xdot, m.offset_error(x), affine)
    m.set_normalization(stats)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.3 * torch.randn_like(p))
    plain = StructuredDynamics(3, 2, hidden, "tanh", (0.1, -0.2, 0.0), affine, (0,)).double()
    plain.load_state_dict(fold_normalization(m.state_dict()))
    with torch.no_grad():
        for a, b in zip(m.AB(x, u), plain.AB(x, u)):
            assert torch.allclose(a, b, rtol=1e-10, atol=1e-10)
        assert not torch.allclose(
            m(x, u), StructuredDynamics(3, 2, hidden, "tanh", (0.1, -0.2, 0.0), affine, (0,)).double()(x, u)
        )
    # A_0, B_0 are the least-squares linear model: with zero subnet output the net is that model
    reg = torch.cat([m.offset_error(x), u], dim=1)
    theta = torch.linalg.lstsq(reg, xdot).solution.T
    assert torch.allclose(stats["A_shift"].reshape(3, 3), theta[:, :3]) and torch.allclose(
        stats["B_shift"].reshape(3, 2), theta[:, 3:]
    )
    ens = EnsembleDynamics(3, 3, 2, hidden, "tanh", None, affine, (), normalize=True).double()
    ens.set_normalization(linear_normalization(x, u, xdot, x, affine))
    with torch.no_grad():
        assert torch.allclose(ens(x, u).mean(0), ens.merged()(x, u), rtol=1e-10, atol=1e-10)


def test_training_normalized_fits_rows_of_different_scale_better_and_retrains_from_its_state():
    data = _data()
    train_cfg = TrainConfig(epochs=40, batch_size=32, lr=3e-3, normalize_loss=True)
    plain = train_mod.fit(data, ModelConfig(hidden=(16, 16), control_affine=True), train_cfg, progress=False)
    cfg = ModelConfig(hidden=(16, 16), control_affine=True, normalize=True)
    norm = train_mod.fit(data, cfg, train_cfg, progress=False)
    assert norm["val_loss"] < 0.5 * plain["val_loss"], (norm["val_loss"], plain["val_loss"])
    # the checkpoint's net is plain and gives the recorded validation loss; the export reads it
    assert "in_scale" not in norm["state_dict"] and "in_scale" in norm["train_state"]
    net = train_mod.build_model(norm)
    t = {k: torch.from_numpy(np.ascontiguousarray(getattr(data, k))).double() for k in ("x", "u", "xdot")}
    _, va = train_mod.split(data, 0.5, 0)
    w = torch.tensor(norm["loss_weight"], dtype=torch.float64)
    with torch.no_grad():
        assert float(losses.loss_fn(net, t["x"][va], t["u"][va], t["xdot"][va], w)) == pytest.approx(
            norm["val_loss"], rel=1e-9
        )
    weights = export.weights_from_checkpoint(norm)
    assert weights.A_layers[0][0].shape == (16, 2)
    # retraining keeps the normalization of the first model and refuses the folded weights
    again = train_mod.fit(
        data,
        cfg,
        TrainConfig(epochs=2, batch_size=32, normalize_loss=True),
        progress=False,
        init_state=train_mod.retrain_state(norm),
    )
    assert torch.equal(again["train_state"]["A_shift"], norm["train_state"]["A_shift"])
    with pytest.raises(ValueError, match="model.normalize"):
        train_mod.fit(data, cfg, TrainConfig(epochs=1), progress=False, init_state=norm["state_dict"])
    ens = train_mod.fit(
        data,
        ModelConfig(hidden=(8,), control_affine=True, normalize=True, ensemble=2),
        TrainConfig(epochs=2, batch_size=32, normalize_loss=True),
        progress=False,
    )
    assert ens["model"]["hidden"] == [16] and "in_scale" in ens["train_state"]


def test_the_field_is_validated_and_in_the_model_hash_only_when_set(tmp_path):
    base = load_problem(write_problem(tmp_path / "a.yaml", small_arm_config()))
    cfg = small_arm_config()
    cfg["model"]["normalize"] = False
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == hashes(base)
    cfg["model"]["normalize"] = True
    p = load_problem(write_problem(tmp_path / "c.yaml", cfg))
    assert p.model.normalize and hashes(p)["model"] != hashes(base)["model"]
    assert hashes(p)["data"] == hashes(base)["data"]
    cfg["model"]["normalize"] = "yes"
    with pytest.raises(ConfigError, match="model.normalize: expected true or false"):
        load_problem(write_problem(tmp_path / "d.yaml", cfg))


def _free_rotor_data(trajectories: int = 16, steps: int = 30, seed: int = 0) -> Dataset:
    """A damped rotor with no restoring force, x = (angle, rate): at rest it stays where it is,
    so the drift is (rate, -0.5 rate), with no term in the angle: A's angle column is zero."""
    return euler_rollouts(
        lambda x, u: np.array([x[1], -0.5 * x[1] + (1 + 0.3 * np.cos(x[0])) * u[0]]), 2, trajectories, steps, seed, DT
    )


def test_zero_A_columns_are_exactly_zero_in_training_the_checkpoint_and_the_export():
    data = _free_rotor_data()
    cfg = ModelConfig(hidden=(16,), control_affine=True, state_offset=(0.4, 0.0), normalize=True, zero_A_columns=(0,))
    ck = train_mod.fit(data, cfg, TrainConfig(epochs=40, batch_size=32, lr=3e-3), progress=False)
    free = train_mod.fit(
        data,
        ModelConfig(hidden=(16,), control_affine=True, state_offset=(0.4, 0.0), normalize=True),
        TrainConfig(epochs=40, batch_size=32, lr=3e-3),
        progress=False,
    )
    x = torch.from_numpy(data.x[:200])
    u = torch.from_numpy(data.u[:200])
    A, _ = train_mod.build_model(ck).AB(x, u)
    assert torch.all(A[:, :, 0] == 0)  # the folded net: exactly zero
    A_free, _ = train_mod.build_model(free).AB(x, u)
    assert float(A_free[:, :, 0].abs().max()) > 1e-3  # the free fit does put something there
    assert ck["val_loss"] < 1.5 * free["val_loss"]  # the truth has the zero column: as good a fit
    # the export (CasADi, from the plain weights) has the zero column too
    ab = export.ab_function(export.weights_from_checkpoint(ck))
    A_ca = np.array(ab(data.x[7], data.u[7])[0])
    assert np.all(A_ca[:, 0] == 0) and np.any(A_ca[:, 1] != 0)
    # the rows of the linear start: no weight on the zero column, the same fit when nothing is zeroed
    t = [torch.from_numpy(np.ascontiguousarray(getattr(data, k))) for k in ("x", "u", "xdot")]
    stats = linear_normalization(*t, t[0], True, (0,))
    assert torch.all(stats["A_shift"].reshape(2, 2)[:, 0] == 0) and torch.all(stats["A_scale"].reshape(2, 2)[:, 0] == 0)
    plain, none = linear_normalization(*t, t[0], True), linear_normalization(*t, t[0], True, ())
    assert all(torch.equal(plain[k], none[k]) for k in plain)


def test_zero_A_columns_is_validated_and_hashed_only_when_set(tmp_path):
    cfg = small_arm_config()
    cfg["model"]["normalize"] = True
    base = hashes(load_problem(write_problem(tmp_path / "a.yaml", cfg)))
    cfg["model"]["zero_A_columns"] = []
    assert hashes(load_problem(write_problem(tmp_path / "b.yaml", cfg))) == base
    cfg["model"]["zero_A_columns"] = [0, 1]
    assert hashes(load_problem(write_problem(tmp_path / "c.yaml", cfg)))["model"] != base["model"]
    cfg["model"]["zero_A_columns"] = [0, 9]
    with pytest.raises(ConfigError, match=r"model\.zero_A_columns: expected state indices in 0\.\.3, got 9"):
        load_problem(write_problem(tmp_path / "d.yaml", cfg))
    cfg["model"]["zero_A_columns"], cfg["model"]["normalize"] = [0], False
    with pytest.raises(ConfigError, match=r"model\.zero_A_columns: needs model\.normalize: true"):
        load_problem(write_problem(tmp_path / "e.yaml", cfg))


_FIT_IN_A_FRESH_PROCESS = """
import hashlib, sys
import numpy as np, torch
sys.path.insert(0, {root!r})
from snocp.model import train
from snocp.problem import ModelConfig, TrainConfig
from snocp.data.dataset import Dataset
rng = np.random.default_rng(0)
x, u = rng.normal(size=(600, 6)), rng.normal(size=(600, 3))
xdot = x @ rng.normal(size=(6, 6)) + u @ rng.normal(size=(3, 6)) + 0.1 * np.tanh(x)
data = Dataset(x=x, u=u, xdot=xdot, traj=np.repeat(np.arange(20), 30), meta={{"dt": 0.05}})
for precision in ("float32", "float64"):
    ckpt = train.fit(data, ModelConfig(hidden=(8,), control_affine=True, normalize=True),
                     TrainConfig(epochs=1, batch_size=64, precision=precision), progress=False)
    state = ckpt["train_state"]
    print(hashlib.sha256(b"".join(state[k].numpy().tobytes() for k in sorted(state))).hexdigest())
"""


def test_a_normalized_fit_is_bitwise_the_same_in_every_process():
    """The same data and config give the same weights to the last bit in fresh processes: the
    least-squares start (gelsd) is reproducible, where torch's default gelsy differed at the
    rounding level from one process to the next (and the 10-link chain's rounds amplified it)."""
    import subprocess
    import sys
    from pathlib import Path

    code = _FIT_IN_A_FRESH_PROCESS.format(root=str(Path(__file__).resolve().parents[1]))
    runs = {
        tuple(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
        for _ in range(4)
    }
    assert len(runs) == 1, runs  # float32 and float64 alike
    assert all(len(digests) == 2 and all(len(d) == 64 for d in digests) for digests in runs), runs
