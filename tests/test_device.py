"""``train.device``: where the fit runs (auto, cpu, cuda, cuda:N). On the CPU the fit, its checkpoint
and its export are bit for bit those of a problem without the field; the device is recorded in the
checkpoint and the export's model info, and is in no hash."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from snocp.model import train as train_mod
from snocp.problem import ConfigError, ModelConfig, TrainConfig, load_problem
from snocp.runs.cache import MODEL_INFO_FILE, hashes
from snocp.runs.pipeline import build
from tests.conftest import euler_rollouts, small_arm_config, write_problem

HAS_CUDA = torch.cuda.is_available()
HERE = "cuda:" if HAS_CUDA else "cpu"  # what auto resolves to on this machine (its start)
ABSENT = object()


def _config(device=ABSENT) -> dict:
    """The small arm with little data (a few trajectories, 2 epochs); ``device`` as train.device."""
    cfg = small_arm_config()
    cfg["data"].update(trajectories=6, max_steps=40)
    cfg["train"].update(epochs=2, batch_size=64)
    if device is not ABSENT:
        cfg["train"]["device"] = device
    return cfg


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """{name: artifacts} of the same problem without the field and with ``train.device: cpu``, each
    in a results folder of its own (their model hash is the same: one folder would reuse the first)."""
    out = {}
    for name, device in (("absent", ABSENT), ("cpu", "cpu")):
        d = tmp_path_factory.mktemp(f"device_{name}")
        out[name] = build(load_problem(write_problem(d / "arm.yaml", _config(device))), d / "results", progress=False)
    return out


def test_auto_trains_here_and_says_so(built):
    """Without the field (auto) this machine's fit ran on the CPU (or its GPU), recorded in the
    checkpoint and in the export's model info (what metrics.json's model record is read from)."""
    art = built["absent"]
    assert art.checkpoint["train"]["device"] == "auto"
    assert art.checkpoint["device"].startswith(HERE)
    if not HAS_CUDA:
        assert art.checkpoint["device"] == "cpu" == str(train_mod.train_device("auto"))
    info = json.loads((art.export_dir / MODEL_INFO_FILE).read_text())
    assert info["device"] == art.checkpoint["device"] == art.model_info["device"]
    assert built["cpu"].checkpoint["device"] == "cpu"


def test_cpu_exports_bit_for_bit_as_without_the_field(built):
    """The .casadi files, the export's weights and every state_dict tensor are identical."""
    a, b = built["absent"], built["cpu"]
    if HAS_CUDA:
        pytest.skip("auto trains on the GPU here: the CPU's fit agrees with it only within a tolerance")
    files = sorted(p.name for p in a.export_dir.iterdir() if p.name != MODEL_INFO_FILE)
    assert files == sorted(p.name for p in b.export_dir.iterdir() if p.name != MODEL_INFO_FILE)
    assert sum(f.endswith(".casadi") for f in files) >= 3
    for f in files:
        assert (a.export_dir / f).read_bytes() == (b.export_dir / f).read_bytes(), f
    sa, sb = a.checkpoint["state_dict"], b.checkpoint["state_dict"]
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].device.type == "cpu" and sa[k].dtype == torch.float64
        assert torch.equal(sa[k], sb[k]), k
    assert a.checkpoint["history"] == b.checkpoint["history"]


def test_the_model_hash_does_not_depend_on_the_device(tmp_path):
    """The same cache entries (data, model, export) and the same problem hash with and without the field."""
    base = load_problem(write_problem(tmp_path / "a.yaml", _config()))
    devices = ["auto", "cpu"] + (["cuda", "cuda:0"] if HAS_CUDA else [])
    for i, device in enumerate(devices):
        p = load_problem(write_problem(tmp_path / f"b{i}.yaml", _config(device)))
        assert p.train.device == device
        assert hashes(p) == hashes(base), device
        sections = ("env", "data", "model", "train", "ocp", "structured", "task", "evaluation", "mppi")
        assert p.section_hash(*sections) == base.section_hash(*sections)
    assert base.train.device == "auto"


@pytest.mark.parametrize(
    "bad, message",
    [
        ("gpu", "expected auto, cpu, cuda or cuda:N, got 'gpu'"),
        ("CPU", "expected auto, cpu, cuda or cuda:N, got 'CPU'"),
        ("cuda:", "expected auto, cpu, cuda or cuda:N, got 'cuda:'"),
        ("cuda:x", "expected auto, cpu, cuda or cuda:N, got 'cuda:x'"),
        ("cuda:-1", "expected auto, cpu, cuda or cuda:N, got 'cuda:-1'"),
        ("cuda:01", "expected auto, cpu, cuda or cuda:N, got 'cuda:01'"),
        (0, "expected auto, cpu, cuda or cuda:N, got 0"),
        (None, "expected auto, cpu, cuda or cuda:N, got None"),
        (["cpu"], "expected auto, cpu, cuda or cuda:N, got list"),
    ],
)
def test_bad_devices_are_one_line_errors(tmp_path, bad, message):
    p = write_problem(tmp_path / "bad.yaml", _config(bad))
    with pytest.raises(ConfigError) as err:
        load_problem(p)
    msg = str(err.value)
    assert msg == f"{p}: train.device: {message}" and "\n" not in msg, msg


def test_a_gpu_asked_for_where_there_is_none_is_a_load_error(tmp_path):
    """``cuda`` (or ``cuda:N``) where torch finds no such device: one line when the problem loads."""
    if HAS_CUDA:
        p = write_problem(tmp_path / "many.yaml", _config(f"cuda:{torch.cuda.device_count()}"))
        with pytest.raises(ConfigError, match=r"^[^\n]*: train\.device: expected cuda:0 \.\. cuda:\d+ "):
            load_problem(p)
        return
    for device in ("cuda", "cuda:0", "cuda:3"):
        p = write_problem(tmp_path / "gpu.yaml", _config(device))
        with pytest.raises(ConfigError) as err:
            load_problem(p)
        msg = str(err.value)
        assert msg.startswith(f"{p}: train.device: {device} asked for, but torch ") and "\n" not in msg, msg
    # the API's own TrainConfig skips the loader: the fit says the same
    with pytest.raises(ValueError, match=r"train\.device: cuda asked for"):
        train_mod.train_device("cuda")


def _data():
    A, B = np.array([[0.0, 1.0], [-4.0, -0.4]]), np.array([[0.0], [2.0]])
    return euler_rollouts(lambda x, u: A @ x + B @ u, 2, 6, 25, 0, 0.05)


MODEL = ModelConfig(hidden=(16,), control_affine=True, state_offset=(0.0, 0.0))
TRAIN = TrainConfig(epochs=2, batch_size=32, lr=3e-3, val_fraction=0.25)


def test_fit_on_cpu_is_the_fit_without_the_field():
    """``fit`` itself, with every loss term and the ensemble's normalization (the terms built on the
    CPU before the epochs): cpu and auto on a CPU machine give the same tensors bit for bit."""
    if HAS_CUDA:
        pytest.skip("auto trains on the GPU here")
    model = replace(MODEL, ensemble=2, normalize=True)
    cfg = replace(TRAIN, control_loss_weight=0.05, control_loss_rows=(1,), jacobian_weight=0.1, rollout_steps=3)
    a = train_mod.fit(_data(), model, cfg, progress=False)
    b = train_mod.fit(_data(), model, replace(cfg, device="cpu"), progress=False)
    assert a["device"] == b["device"] == "cpu"
    for key in ("state_dict", "train_state"):
        assert all(torch.equal(a[key][k], b[key][k]) for k in a[key]), key
    assert a["history"] == b["history"]


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
def test_a_gpu_fit_is_a_cpu_checkpoint_close_to_the_cpus():
    """On a GPU: the checkpoint is float64 on the CPU and records the GPU; its weights agree with
    the CPU's fit within rounding (the same start, batches and normalization, other kernels)."""
    cpu = train_mod.fit(_data(), MODEL, replace(TRAIN, device="cpu"), progress=False)
    gpu = train_mod.fit(_data(), MODEL, replace(TRAIN, device="cuda"), progress=False)
    assert gpu["device"].startswith("cuda:")
    for k, v in gpu["state_dict"].items():
        assert v.device.type == "cpu" and v.dtype == cpu["state_dict"][k].dtype
        torch.testing.assert_close(v, cpu["state_dict"][k], rtol=1e-6, atol=1e-8)
