"""train.members (snocp/model/members.py): K models fitted with the seeds train.seed + k, each cached as
that seed's one model would be, averaged into one structured net; the same fits in processes of
their own; retraining (data aggregation) refits every member from its own weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from snocp.data import dataset as dataset_mod
from snocp.model import members as members_mod
from snocp.model import train as train_mod
from snocp.problem import load_problem
from snocp.runs.cache import hashes
from snocp.runs.pipeline import build
from tests.conftest import small_arm_config, write_problem


def _cfg(**train) -> dict:
    cfg = small_arm_config()
    cfg["data"].update(trajectories=30, max_steps=60)
    cfg["model"]["hidden"] = [8, 8]
    cfg["train"].update(epochs=3, **train)
    return cfg


def test_members_are_the_seeds_models_averaged_each_cached_as_its_seeds(tmp_path):
    problem = load_problem(write_problem(tmp_path / "m.yaml", _cfg(members=2, processes=2)))
    art = build(problem, tmp_path / "r", progress=False)
    ck = art.checkpoint
    assert [m["seed"] for m in ck["members"]] == [problem.train.seed, problem.train.seed + 1]
    assert ck["model"]["hidden"] == [16, 16]
    # member 2 is the model a problem with train.seed + 1 trains: that problem finds it cached
    single = load_problem(write_problem(tmp_path / "s.yaml", _cfg(seed=problem.train.seed + 1)))
    assert hashes(single)["model"] == ck["members"][1]["hash"] != hashes(problem)["model"]
    again = build(single, tmp_path / "r", progress=False)
    assert "model" not in again.built
    data = dataset_mod.load(art.data_path)
    x, u = torch.from_numpy(data.x[:50]).double(), torch.from_numpy(data.u[:50]).double()
    seed_models = [
        train_mod.build_model(train_mod.load_checkpoint(tmp_path / "r" / "cache" / f"model-{m['hash']}.pt"))
        for m in ck["members"]
    ]
    with torch.no_grad():
        mean = sum(m(x, u) for m in seed_models) / 2
        assert torch.allclose(train_mod.build_model(ck)(x, u), mean, atol=1e-12)
        assert not torch.allclose(seed_models[0](x, u), seed_models[1](x, u))
    # the mean's validation loss is on data no member trained on
    splits = [set(train_mod.split(data, problem.train.val_fraction, m["seed"])[1]) for m in ck["members"]]
    assert ck["val_samples"] == len(splits[0] & splits[1]) > 0 and np.isfinite(ck["val_loss"])
    # fitted one after the other in this process: the same bits as in processes of their own
    seq = load_problem(write_problem(tmp_path / "q.yaml", _cfg(members=2)))
    assert hashes(seq) == hashes(problem)
    art_seq = build(seq, tmp_path / "r2", progress=False)
    for k, v in ck["state_dict"].items():
        assert torch.equal(v, art_seq.checkpoint["state_dict"][k]), k


def test_refit_retrains_every_member_from_its_own_weights(tmp_path):
    problem = load_problem(write_problem(tmp_path / "m.yaml", _cfg(members=2)))
    art = build(problem, tmp_path / "r", progress=False)
    data = dataset_mod.load(art.data_path)
    again = members_mod.refit(art.checkpoint, data, problem.model, problem.train, progress=False, epochs=1)
    assert [m["seed"] for m in again["members"]] == [m["seed"] for m in art.checkpoint["members"]]
    for before, after in zip(art.checkpoint["members"], again["members"]):
        assert len(after["history"]) == 1
        changed = [not torch.equal(before["state"][k], after["state"][k]) for k in before["state"]]
        assert any(changed)
    # from its own weights, not afresh: one epoch from the trained members stays near them
    fresh = members_mod.average(
        members_mod.fit_members(data, problem.model, problem.train, [0, 1], False, epochs=1), data, problem.train
    )
    assert again["val_loss"] < fresh["val_loss"]


def test_an_interrupted_members_fit_keeps_the_members_done(tmp_path, monkeypatch):
    problem = load_problem(write_problem(tmp_path / "m.yaml", _cfg(members=2)))
    real_fit = train_mod.fit

    def fit(dataset, model_cfg, train_cfg, *args, **kwargs):
        if train_cfg.seed == problem.train.seed + 1:
            raise KeyboardInterrupt
        return real_fit(dataset, model_cfg, train_cfg, *args, **kwargs)

    monkeypatch.setattr(train_mod, "fit", fit)
    try:
        build(problem, tmp_path / "r", progress=False)
    except KeyboardInterrupt:
        pass
    else:
        raise AssertionError("the second member's fit was not reached")
    first = load_problem(write_problem(tmp_path / "s.yaml", _cfg()))  # member 1 = train.seed's one model
    assert (tmp_path / "r" / "cache" / f"model-{hashes(first)['model']}.pt").exists()
    assert not (tmp_path / "r" / "cache" / f"model-{hashes(problem)['model']}.pt").exists()
    monkeypatch.setattr(train_mod, "fit", real_fit)
    fitted = []
    monkeypatch.setattr(train_mod, "fit", lambda d, m, t, *a, **k: fitted.append(t.seed) or real_fit(d, m, t, *a, **k))
    art = build(problem, tmp_path / "r", progress=False)
    assert fitted == [problem.train.seed + 1] and len(art.checkpoint["members"]) == 2


def test_the_members_disagreement_is_their_spread_and_grows_off_the_data(tmp_path):
    """member_models rebuilds each member (their mean is the model); disagreement is the members'
    spread in units of each xdot entry's, zero where they agree and larger far from the data."""
    cfg = _cfg(members=2)
    cfg["model"]["normalize"] = True  # the members' states are the normalized nets': folded back
    problem = load_problem(write_problem(tmp_path / "m.yaml", cfg))
    art = build(problem, tmp_path / "r", progress=False)
    data = dataset_mod.load(art.data_path)
    x, u = data.x[:200], data.u[:200]
    models = members_mod.member_models(art.checkpoint)
    with torch.no_grad():
        preds = [m(torch.from_numpy(x), torch.from_numpy(u)).numpy() for m in models]
        mean = train_mod.build_model(art.checkpoint)(torch.from_numpy(x), torch.from_numpy(u)).numpy()
    assert np.allclose((preds[0] + preds[1]) / 2, mean, atol=1e-10)
    scale = data.xdot.std(axis=0)
    d = members_mod.disagreement(art.checkpoint, x, u, scale)
    expected = np.linalg.norm(np.abs(preds[0] - preds[1]) / 2 / scale, axis=1)  # two members' std about their mean
    assert d.shape == (200,) and np.allclose(d, expected)
    far = members_mod.disagreement(art.checkpoint, x + 3 * data.x.std(axis=0), u, scale)
    assert np.median(far) > 2 * np.median(d)
    single = load_problem(write_problem(tmp_path / "one.yaml", _cfg()))
    one = build(single, tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="no members"):
        members_mod.member_models(one.checkpoint)
