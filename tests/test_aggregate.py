"""Closed-loop data aggregation (snocp.runs.aggregate, ``data.aggregation``) on the small arm: a round
adds the controller's own transitions and retrains from the previous weights, rounds are cached
by hashes of their own and reused, bad fields are one-line errors, metrics.json has the rounds."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from snocp.data import dataset as dataset_mod
from snocp.model import train as train_mod
from snocp.problem import ConfigError, load_problem
from snocp.runs.aggregate import closed_loop_episodes, round_hashes
from snocp.runs.cache import hashes
from snocp.runs.pipeline import build
from tests.conftest import ROOT, small_arm_config, write_problem

AGG = {"rounds": 1, "episodes": 2, "steps": 12, "noise": 0.2, "epochs": 3, "seed": 100, "select": "last"}


def agg_config(**agg) -> dict:
    cfg = small_arm_config()
    cfg["data"]["aggregation"] = {**AGG, **agg}
    return cfg


@pytest.fixture
def results(small_arm, tmp_path):
    """A copy of the small arm's cache (random data, first model, export), so rounds start from it."""
    _, _, src = small_arm
    dst = tmp_path / "results"
    shutil.copytree(src / "cache", dst / "cache")
    return dst


def test_aggregation_keeps_the_first_model_shared(tmp_path):
    """data.aggregation is not part of the data's or the first model's hash."""
    plain = load_problem(write_problem(tmp_path / "a.yaml", small_arm_config()))
    agg = load_problem(write_problem(tmp_path / "b.yaml", agg_config()))
    assert hashes(plain) == hashes(agg)


def test_a_round_adds_closed_loop_transitions_and_retrains(small_arm, results, tmp_path):
    _, first, _ = small_arm
    problem = load_problem(write_problem(tmp_path / "agg.yaml", agg_config()))
    art = build(problem, results, progress=False)
    assert art.built == ["round 1"]
    (rnd,) = art.rounds
    base = dataset_mod.load(first.data_path)
    new = dataset_mod.load(art.data_path)
    # the closed loop's own transitions: at most episodes x steps, each a consistent Euler sample
    assert 0 < new.samples <= AGG["episodes"] * AGG["steps"] and rnd["new_samples"] == new.samples
    same = new.traj[1:] == new.traj[:-1]
    assert np.allclose((new.x[1:] - new.x[:-1])[same], new.xdot[:-1][same] * problem.env.dt)
    assert set(np.unique(new.traj)).isdisjoint(np.unique(base.traj))
    # noisy controls stay within the control box
    assert np.all(new.u >= np.array(problem.ocp.u_lower) - 1e-6) and np.all(
        new.u <= np.array(problem.ocp.u_upper) + 1e-6
    )
    # retrained on random data + the round, from the previous weights (3 epochs: close to them)
    assert art.checkpoint["samples"] == base.samples + new.samples == rnd["samples"]
    assert len(art.checkpoint["history"]) == AGG["epochs"]
    assert art.checkpoint_path != first.checkpoint_path and art.export_dir != first.export_dir
    changed = [
        not torch.equal(art.checkpoint["state_dict"][k], first.checkpoint["state_dict"][k])
        for k in first.checkpoint["state_dict"]
        if k.endswith("weight")
    ]
    assert any(changed)
    assert np.isfinite(rnd["loss_on_new_data"]) and rnd["loss_on_new_data"] > 0
    assert rnd["val_loss_before"] == pytest.approx(first.checkpoint["val_loss"])
    assert 0.0 <= rnd["success_rate"] <= 1.0 and rnd["episodes"] == AGG["episodes"]
    assert 0 < rnd["horizon_error_median"] <= rnd["horizon_error_p90"] < np.inf
    assert (art.export_dir / "COMPLETE").exists()


def test_rounds_on_processes_start_them_once_and_build_the_same_model(small_arm, tmp_path, monkeypatch):
    """``data.aggregation.processes: 2``: two rounds and their selection sets (select: monotone) on
    one pair of processes, started once for the whole aggregation; the same rounds and model as
    in this process."""
    _, _, src = small_arm
    from snocp.runs import round_episodes

    started = []

    class Counted(round_episodes.Workers):
        def __init__(self, problem, modes, workers=1, ray_address=None):
            started.append(workers)
            super().__init__(problem, modes, workers, ray_address)

    monkeypatch.setattr(round_episodes, "Workers", Counted)
    arts = {}
    for k in (1, 2):
        results = tmp_path / f"r{k}"
        shutil.copytree(src / "cache", results / "cache")
        cfg = agg_config(rounds=2, episodes=2, steps=8, select="monotone", processes=k)
        arts[k] = build(load_problem(write_problem(tmp_path / f"p{k}.yaml", cfg)), results, progress=False)
    assert started.count(2) == 1  # the pair: once, for 2 rounds and 3 selection sets
    assert arts[1].built == arts[2].built == ["round 1", "round 2"]
    for a, b in zip(arts[1].rounds, arts[2].rounds):
        for key in ("success_rate", "new_samples", "selection_set_success", "adopted"):
            assert a[key] == b[key], key
    for key, v in arts[1].checkpoint["state_dict"].items():
        assert torch.equal(v, arts[2].checkpoint["state_dict"][key]), key


def test_round_episodes_are_disjoint_from_the_evaluation(tmp_path):
    from snocp.runs.aggregate import episodes_problem
    from snocp.runs.episode import episode_setup

    problem = load_problem(write_problem(tmp_path / "agg.yaml", agg_config()))
    evaluation = episode_setup(problem)
    rounds = episode_setup(episodes_problem(problem, 1), AGG["episodes"])
    starts = {tuple(x0) for x0, _, _ in evaluation}
    assert not starts & {tuple(x0) for x0, _, _ in rounds}
    assert not {s for _, _, s in evaluation} & {s for _, _, s in rounds}


def test_cache_key_follows_the_aggregation_settings(tmp_path):
    def round_keys(**agg):
        p = load_problem(write_problem(tmp_path / "p.yaml", agg_config(**agg)))
        return round_hashes(p, hashes(p)["model"])

    base = round_keys(rounds=2)
    assert len(set(base)) == 2
    assert round_keys(rounds=3)[:2] == base  # more rounds: the first ones are the same
    for change in (
        {"noise": 0.3},
        {"episodes": 3},
        {"steps": 13},
        {"epochs": 4},
        {"seed": 7},
        {"quiet_steps": 2},
        {"lr": 1e-4},
        {"repeat": 3},
        {"closed_loop_starts": 0.5},
    ):
        assert round_keys(rounds=2, **change)[0] != base[0], change
    cfg = agg_config(rounds=2)
    cfg["ocp"]["horizon"] = 10  # the closed loop depends on the controller
    p = load_problem(write_problem(tmp_path / "q.yaml", cfg))
    assert round_hashes(p, hashes(p)["model"])[0] != base[0]
    cfg = agg_config(rounds=2)
    cfg["evaluation"]["episodes"] = 5  # only what the evaluation runs: rounds kept
    p = load_problem(write_problem(tmp_path / "r.yaml", cfg))
    assert round_hashes(p, hashes(p)["model"]) == base
    assert round_keys(rounds=2, processes=2) == base  # where the episodes run: the same rounds
    assert round_keys(rounds=2, processes=2, select="monotone") == round_keys(rounds=2, select="monotone")


def test_a_rounds_episodes_on_processes_equal_those_in_this_process(small_arm, tmp_path):
    """``data.aggregation.processes``: the round's episodes side by side in spawned processes are
    the episodes of one process (the same noise, the same plant), in their order."""
    _, first, _ = small_arm
    episodes = {}
    for k in (1, 2):
        p = load_problem(write_problem(tmp_path / f"p{k}.yaml", agg_config(episodes=3, steps=10, processes=k)))
        episodes[k] = closed_loop_episodes(p, first.export_dir, first.checkpoint, 1, False)
    assert [e.index for e in episodes[2]] == [0, 1, 2]
    for a, b in zip(episodes[1], episodes[2]):
        assert np.array_equal(a.X, b.X) and np.array_equal(a.U, b.U)
        assert (a.success, a.final_error, a.cost) == (b.success, b.final_error, b.cost)


def test_the_rounds_run_the_controller_of_data_aggregation_controller(results, tmp_path):
    """data.aggregation.controller replaces fields of the rounds' ocp and structured sections
    only: the deployed controller is the file's, and the rounds are those of a file whose own
    controller is the rounds' (the same hashes, so the second build reuses the first's round)."""
    rounds_ctrl = {"ocp": {"horizon": 8}, "structured": {"sqp_iterations": 2}}
    explore = agg_config(controller=rounds_ctrl)
    p = load_problem(write_problem(tmp_path / "explore.yaml", explore))
    plain = agg_config()
    plain["ocp"]["horizon"] = 8
    plain.setdefault("structured", {})["sqp_iterations"] = 2
    q = load_problem(write_problem(tmp_path / "plain.yaml", plain))
    assert p.ocp.horizon == 12 and p.data.aggregation.controller.ocp.horizon == 8
    assert p.data.aggregation.controller.ocp.R == p.ocp.R  # the fields not given are the file's
    assert p.structured.sqp_iterations != 2 and p.data.aggregation.controller.structured.sqp_iterations == 2
    from snocp.runs.aggregate import episodes_problem

    assert episodes_problem(p, 1).ocp == q.ocp and episodes_problem(p, 1).structured == q.structured
    assert round_hashes(p, hashes(p)["model"]) == round_hashes(q, hashes(q)["model"])
    own = load_problem(write_problem(tmp_path / "a.yaml", agg_config()))  # the rounds on the file's controller
    assert hashes(own)["model"] == hashes(p)["model"]
    assert round_hashes(p, hashes(p)["model"])[0] != round_hashes(own, hashes(own)["model"])[0]
    built = build(p, results, progress=False)
    assert built.built == ["round 1"]
    again = build(q, results, progress=False)
    assert again.built == [] and again.checkpoint_path == built.checkpoint_path


def test_a_rerun_reuses_finished_rounds(results, tmp_path):
    one = load_problem(write_problem(tmp_path / "one.yaml", agg_config(rounds=1)))
    first = build(one, results, progress=False)
    two = load_problem(write_problem(tmp_path / "two.yaml", agg_config(rounds=2)))
    second = build(two, results, progress=False)
    assert second.built == ["round 2"]  # round 1 reused, round 2 run
    assert second.rounds[0] == {**first.rounds[0], "reused": True}
    assert second.rounds[1]["samples_before"] == first.rounds[0]["samples"]
    again = build(two, results, progress=False)
    assert again.built == [] and [r["reused"] for r in again.rounds] == [True, True]
    # a round whose model is missing (an interrupted retraining) is retrained from its cached data
    again.checkpoint_path.unlink()
    resumed = build(two, results, progress=False)
    assert resumed.built == ["round 2"]
    assert resumed.rounds[1]["new_samples"] == again.rounds[1]["new_samples"]
    assert train_mod.load_checkpoint(resumed.checkpoint_path)["samples"] == again.checkpoint["samples"]


def test_quiet_steps_apply_the_plan_unperturbed(results, tmp_path):
    """With every step quiet the noise never reaches the plant: the transitions are the noiseless
    closed loop's, sample for sample (the MPC is deterministic)."""
    quiet = build(
        load_problem(write_problem(tmp_path / "q.yaml", agg_config(noise=0.5, quiet_steps=AGG["steps"]))),
        results,
        progress=False,
    )
    clean = build(load_problem(write_problem(tmp_path / "c.yaml", agg_config(noise=0.0))), results, progress=False)
    noisy = build(load_problem(write_problem(tmp_path / "n.yaml", agg_config(noise=0.5))), results, progress=False)
    q, c, n = (dataset_mod.load(a.data_path) for a in (quiet, clean, noisy))
    assert q.samples == c.samples and np.allclose(q.u, c.u, atol=1e-6) and np.allclose(q.x, c.x)
    assert n.samples != c.samples or not np.allclose(n.u, c.u, atol=1e-3)


BAD = [
    ({"quiet_steps": 13}, "data.aggregation.quiet_steps: expected at most the round episodes' 12 steps"),
    ({"quiet_steps": -1}, "data.aggregation.quiet_steps: expected an integer >= 0, got -1"),
    ({"lr": 0}, "data.aggregation.lr: expected a positive number, got 0.0"),
    ({"rounds": 0}, "data.aggregation.rounds: expected a positive integer, got 0"),
    ({"rounds": "3"}, "data.aggregation.rounds: expected an integer, got '3'"),
    ({"episodes": 1.5}, "data.aggregation.episodes: expected an integer, got 1.5"),
    ({"noise": -0.1}, "data.aggregation.noise: expected a number >= 0.0, got -0.1"),
    ({"noise": float("nan")}, "data.aggregation.noise: expected a finite number, got nan"),
    ({"steps": 0}, "data.aggregation.steps: expected a positive integer, got 0"),
    ({"epochs": True}, "data.aggregation.epochs: expected an integer, got True"),
    (
        {"seed": 0, "rounds": 3},
        "data.aggregation.seed: expected the rounds' seeds 1..3 (seed + 1 .. seed + rounds) "
        "disjoint from evaluation.seed, got 0 (evaluation.seed 1)",
    ),
    ({"seed": 0, "rounds": 1}, "data.aggregation.seed: expected the rounds' seeds 1..1"),  # round 1 draws seed + 1
    ({"select": "first"}, "data.aggregation.select: expected one of last, best, monotone, got 'first'"),
    ({"repeat": 0}, "data.aggregation.repeat: expected a positive integer, got 0"),
    ({"round": 2}, "data.aggregation.round: unknown key (did you mean 'rounds'?)"),
    ({"closed_loop_starts": 1.5}, "data.aggregation.closed_loop_starts: expected a number <= 1.0, got 1.5"),
    ({"controller": {"opc": {}}}, "data.aggregation.controller.opc: unknown key (did you mean 'ocp'?)"),
    ({"controller": {"ocp": 3}}, "data.aggregation.controller.ocp: expected a mapping of the ocp fields"),
    ({"controller": {"ocp": {"horizon": 0}}}, "data.aggregation.controller.ocp.horizon: expected a positive integer"),
    ({"controller": {"ocp": {"Q": [1.0]}}}, "data.aggregation.controller.ocp.Q: expected 4 entries, got 1"),
    (
        {"controller": {"ocp": {"u_lower": [-1.0, -1.0, -1.0]}}},
        "data.aggregation.controller.ocp.u_lower: expected 2 entries (the control's size, "
        "as the file's ocp.u_lower), got 3",
    ),
    (
        {"controller": {"ocp": {"stage_cost": "no_such_module_here:cost"}}},
        "data.aggregation.controller.ocp.stage_cost: cannot load 'no_such_module_here:cost'",
    ),
    (
        {"controller": {"structured": {"disturbance_gain": -1}}},
        "data.aggregation.controller.structured.disturbance_gain: expected a number >= 0.0, got -1",
    ),
    ({"processes": 0}, "data.aggregation.processes: expected a positive integer, got 0"),
    (
        {"start_weights": "spread"},
        "data.aggregation.start_weights: expected one of uniform, disagreement, got 'spread'",
    ),
    (
        {"start_weights": "disagreement"},
        "data.aggregation.start_weights: disagreement is the spread of the members' predictions: "
        "expected train.members >= 2, got 1",
    ),
]


@pytest.mark.parametrize("agg,message", BAD)
def test_bad_aggregation_fields_are_one_line_errors(tmp_path, agg, message):
    p = write_problem(tmp_path / "x.yaml", agg_config(**agg))
    with pytest.raises(ConfigError) as exc:
        load_problem(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and message in msg and "\n" not in msg, msg


def test_aggregation_not_a_mapping(tmp_path):
    cfg = small_arm_config()
    cfg["data"]["aggregation"] = [1, 2]
    p = write_problem(tmp_path / "x.yaml", cfg)
    with pytest.raises(ConfigError, match=r"data.aggregation: expected a mapping, got list"):
        load_problem(p)
    cfg["data"]["aggregation"] = None  # null: no aggregation
    assert load_problem(write_problem(tmp_path / "y.yaml", cfg)).data.aggregation is None


def test_cli_bad_aggregation_field_exit_2(tmp_path):
    p = write_problem(tmp_path / "x.yaml", agg_config(rounds=-1))
    out = subprocess.run(
        [sys.executable, "-m", "snocp.cli", "solve", str(p), "--results-dir", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert lines == [f"{p}: data.aggregation.rounds: expected a positive integer, got -1"], out.stderr
    assert not (tmp_path / "r").exists()


def test_metrics_json_carries_the_rounds(results, tmp_path):
    from snocp.runs.solve import solve

    problem = load_problem(write_problem(tmp_path / "agg.yaml", agg_config(rounds=2)))
    m = solve(problem, results, episodes=1, modes=("structured",), progress=False)
    on_disk = json.loads((results / problem.name / "latest" / "metrics.json").read_text())
    rounds = on_disk["aggregation"]["rounds"]
    assert [r["round"] for r in rounds] == [1, 2] == [r["round"] for r in m["aggregation"]["rounds"]]
    for key in ("success_rate", "loss_on_new_data", "val_loss", "samples", "new_samples", "collect_s", "train_s"):
        assert all(np.isfinite(r[key]) for r in rounds), key
    assert on_disk["model"]["samples"] == rounds[-1]["samples"]  # the final model is evaluated
    assert on_disk["run"]["cache"]["built"] == ["round 1", "round 2"]
    assert (results / problem.name / "latest" / "aggregation.png").stat().st_size > 0


def test_select_prefers_success_then_final_error_then_the_later_model():
    from snocp.runs.aggregate import select

    def m(success, error):
        return {"success_rate": success, "final_error_median": error}

    assert select([m(0.5, 0.1), m(0.7, 0.3), m(0.6, 0.01)]) == 1
    assert select([m(0.5, 0.1), m(0.5, 0.05), m(0.5, 0.2)]) == 1
    assert select([m(0.5, 0.1), m(0.5, 0.1)]) == 1


def test_select_best_seeds_include_the_measurement(tmp_path):
    cfg = agg_config(seed=3, rounds=1)
    cfg["evaluation"]["seed"] = 5
    assert load_problem(write_problem(tmp_path / "a.yaml", cfg)).data.aggregation.select == "last"  # seed 4 only
    cfg["data"]["aggregation"]["select"] = "best"  # seeds 4, 5
    with pytest.raises(
        ConfigError,
        match=r"data.aggregation.seed: expected the rounds' seeds 4..5 \(seed \+ 1 .. "
        r"seed \+ rounds \+ 1\) disjoint from evaluation.seed",
    ):
        load_problem(write_problem(tmp_path / "b.yaml", cfg))


def test_select_best_measures_the_last_model_and_uses_the_best(small_arm, results, tmp_path):
    from snocp.runs.plots import aggregation_plot

    _, first, _ = small_arm
    last = load_problem(write_problem(tmp_path / "last.yaml", agg_config(rounds=2)))
    best = load_problem(write_problem(tmp_path / "best.yaml", agg_config(rounds=2, select="best")))
    h = round_hashes(best, first.checkpoint["hash"], 3)
    assert round_hashes(last, first.checkpoint["hash"]) == h[:2]  # select is not in the rounds' hash
    art = build(best, results, progress=False)
    assert art.built == ["round 1", "round 2", "measure round 2"]
    sel = art.selection
    measure = dataset_mod.load(results / "cache" / f"round-{h[2]}.npz")  # the measurement is round 3's data
    assert sel["measure"]["round"] == 3 and sel["measure"]["hash"] == h[2] == measure.meta["hash"]
    assert 0 < measure.samples <= AGG["episodes"] * AGG["steps"]
    # model k drove round k + 1's episodes; the one chosen did best among them
    measured = [r["success_rate"] for r in art.rounds] + [sel["measure"]["success_rate"]]
    assert [r["model_success"] for r in art.rounds] == measured[1:] and sel["first_model_success"] == measured[0]
    k = sel["selected_round"]
    assert measured[k] == max(measured)
    expected = first.checkpoint_path if k == 0 else results / "cache" / f"round-{h[k - 1]}.pt"
    assert art.checkpoint_path == expected and art.checkpoint["hash"] == (
        first.checkpoint["hash"] if k == 0 else h[k - 1]
    )
    # cached: nothing rebuilt, the same choice; one more round reuses the measurement as its data
    again = build(best, results, progress=False)
    assert again.built == [] and again.selection == sel
    mtime = (results / "cache" / f"round-{h[2]}.npz").stat().st_mtime_ns
    more = build(load_problem(write_problem(tmp_path / "more.yaml", agg_config(rounds=3))), results, progress=False)
    assert more.built == ["round 3"] and more.rounds[2]["hash"] == h[2]
    assert (results / "cache" / f"round-{h[2]}.npz").stat().st_mtime_ns == mtime
    aggregation_plot(art.rounds, tmp_path / "agg.png", "best", sel)
    assert (tmp_path / "agg.png").stat().st_size > 0


def test_horizon_error_is_zero_on_the_models_own_rollouts_and_sees_a_drift(small_arm, tmp_path):
    """Along Euler rollouts of the model itself the horizon prediction is exact; on a plant with
    a constant 0.01 more in one xdot entry it is off by about horizon x dt x 0.01 at the end."""
    from snocp.data.dataset import Dataset
    from snocp.runs.aggregate import horizon_error

    _, first, _ = small_arm
    problem = load_problem(write_problem(tmp_path / "agg.yaml", agg_config()))
    net, dt, H = train_mod.build_model(first.checkpoint), problem.env.dt, problem.ocp.horizon

    def model_xdot(x, u):
        with torch.no_grad():
            return net(torch.tensor(x)[None], torch.tensor(u)[None])[0].numpy()

    def rollouts(field):
        rng = np.random.default_rng(0)
        xs, us, xdots, trajs = [], [], [], []
        for i in range(3):
            x = rng.uniform(-0.5, 0.5, problem.nx)
            for _ in range(H + 5):
                u = rng.uniform(problem.ocp.u_lower, problem.ocp.u_upper)
                xdot = field(x, u)
                xs.append(x), us.append(u), xdots.append(xdot), trajs.append(i)
                x = x + dt * xdot
        return Dataset(np.array(xs), np.array(us), np.array(xdots), np.array(trajs), {"dt": dt})

    data = rollouts(model_xdot)
    med, p90 = horizon_error(problem, first.checkpoint, data)
    assert med < 1e-9 and p90 < 1e-9
    c = 0.01
    drifted = rollouts(lambda x, u: model_xdot(x, u) + c * np.eye(problem.nx)[1])  # a plant the model misses
    med2, _ = horizon_error(problem, first.checkpoint, drifted)
    assert 0.5 * H * dt * c < med2 < 2 * H * dt * c  # 1.12x here: the drift also moves the angle
    short = Dataset(*(a[: H - 1] for a in (data.x, data.u, data.xdot, data.traj)), {"dt": dt})
    assert all(np.isnan(horizon_error(problem, first.checkpoint, short)))


def test_select_monotone_keeps_a_round_model_only_if_it_is_no_worse(small_arm, results, tmp_path):
    """select: monotone scores each model on one fixed, noise-free set of episodes; the selected
    model's score never goes down, a round collects with the selected model and retrains from its
    weights, and the scores are cached."""
    from snocp.runs.plots import aggregation_plot
    from snocp.runs.selection import at_least_as_good

    _, first, _ = small_arm
    problem = load_problem(write_problem(tmp_path / "mono.yaml", agg_config(rounds=3, select="monotone")))
    last = load_problem(write_problem(tmp_path / "last.yaml", agg_config(rounds=3)))
    h = round_hashes(problem, first.checkpoint["hash"])
    assert h != round_hashes(last, first.checkpoint["hash"])  # its rounds collect with another model
    art = build(problem, results, progress=False)
    assert art.built == ["round 1", "round 2", "round 3"]
    sel, rounds = art.selection, art.rounds
    assert sel["select"] == "monotone" and sel["selection_set"]["seed"] == AGG["seed"]
    assert sel["selection_set"]["episodes"] == AGG["episodes"]
    chosen = [sel["first_model_success"]] + [r["selected_success"] for r in rounds]
    assert chosen == sorted(chosen)  # never worse than the round before
    selected, val_loss = 0, {0: first.checkpoint["val_loss"]}
    for r, rnd in enumerate(rounds, start=1):
        val_loss[r] = rnd["val_loss"]
        # the round's episodes were driven by the model selected before it
        assert rnd["val_loss_before"] == pytest.approx(val_loss[selected])
        if rnd["adopted"]:
            selected = r
        assert rnd["selected_round"] == selected
    assert sel["selected_round"] == selected
    assert art.checkpoint["hash"] == (first.checkpoint["hash"] if selected == 0 else h[selected - 1])
    # the comparison itself: success first, then the lower final error, ties adopt the newer model
    assert at_least_as_good(
        {"success_rate": 0.5, "final_error_median": 0.1}, {"success_rate": 0.5, "final_error_median": 0.1}
    )
    assert not at_least_as_good(
        {"success_rate": 0.5, "final_error_median": 0.2}, {"success_rate": 0.5, "final_error_median": 0.1}
    )
    assert at_least_as_good(
        {"success_rate": 1.0, "final_error_median": 0.9}, {"success_rate": 0.5, "final_error_median": 0.1}
    )
    # cached: the same rounds and scores, nothing rebuilt, no episode run
    assert len(list((results / "cache").glob("select-*.json"))) == 4  # the first model and the three rounds'
    again = build(problem, results, progress=False)
    assert again.built == [] and again.selection == sel
    keys = ("selection_set_success", "adopted", "selected_round", "selected_success", "success_rate")
    assert [{k: r[k] for k in keys} for r in again.rounds] == [{k: r[k] for k in keys} for r in rounds]
    aggregation_plot(art.rounds, tmp_path / "agg.png", "monotone", sel)
    assert (tmp_path / "agg.png").stat().st_size > 0


def test_select_monotone_seeds_include_the_selection_set(tmp_path):
    cfg = agg_config(seed=1, rounds=1, select="monotone")  # the selection set's seed is 1 itself
    with pytest.raises(ConfigError, match=r"data.aggregation.seed: expected the rounds' seeds 1..2 \(seed .. seed"):
        load_problem(write_problem(tmp_path / "a.yaml", cfg))


def test_select_monotone_selection_episodes_sets_the_selection_sets_size(small_arm, results, tmp_path):
    """``selection_episodes``: the selection set has that many episodes (the rounds keep
    ``episodes``); in the rounds' hash only when set; a positive integer."""
    _, first, _ = small_arm
    plain = load_problem(write_problem(tmp_path / "plain.yaml", agg_config(select="monotone")))
    same = load_problem(write_problem(tmp_path / "same.yaml", agg_config(select="monotone", selection_episodes=None)))
    wide = load_problem(write_problem(tmp_path / "wide.yaml", agg_config(select="monotone", selection_episodes=5)))
    h = first.checkpoint["hash"]
    assert round_hashes(same, h) == round_hashes(plain, h) != round_hashes(wide, h)
    art = build(wide, results, progress=False)
    assert art.selection["selection_set"]["episodes"] == 5
    assert art.rounds[0]["episodes"] == AGG["episodes"]
    with pytest.raises(ConfigError, match=r"data\.aggregation\.selection_episodes: expected a positive integer, got 0"):
        load_problem(write_problem(tmp_path / "bad.yaml", agg_config(select="monotone", selection_episodes=0)))
    with pytest.raises(
        ConfigError, match=r"selection_episodes: only select: monotone scores a selection set \(select is 'last'\)"
    ):
        load_problem(write_problem(tmp_path / "last.yaml", agg_config(select="last", selection_episodes=40)))


def test_closed_loop_starts_need_a_plant_that_takes_a_start_state(tmp_path):
    cfg = agg_config(closed_loop_starts=0.5)
    del cfg["evaluation"]["start_low"], cfg["evaluation"]["start_high"]
    p = write_problem(tmp_path / "x.yaml", cfg)
    with pytest.raises(ConfigError, match=r"data.aggregation.closed_loop_starts: sets each episode's start state") as e:
        load_problem(p)
    assert "\n" not in str(e.value)


def _starts(dataset) -> np.ndarray:
    """The first state of each trajectory, in order."""
    first = np.r_[True, dataset.traj[1:] != dataset.traj[:-1]]
    return dataset.x[first]


def test_closed_loop_starts_start_later_rounds_on_the_earlier_closed_loops(results, tmp_path):
    """closed_loop_starts: 0.5 of 2 episodes: round 2's first episode starts at a state of round 1's
    transitions, its second from the start box, as do round 1's (no closed loop before it)."""
    base = dict(rounds=2, episodes=2)
    art = build(
        load_problem(write_problem(tmp_path / "c.yaml", agg_config(**base, closed_loop_starts=0.5))),
        results,
        progress=False,
    )
    box = build(load_problem(write_problem(tmp_path / "b.yaml", agg_config(**base))), results, progress=False)
    cache = results / "cache"
    r1, r2 = (dataset_mod.load(cache / f"round-{m['hash']}.npz") for m in art.rounds)
    b1, b2 = (dataset_mod.load(cache / f"round-{m['hash']}.npz") for m in box.rounds)
    assert np.array_equal(r1.x, b1.x)  # round 1: the same episodes
    s2, sb2 = _starts(r2), _starts(b2)
    assert len(s2) == 2
    assert np.min(np.abs(r1.x - s2[0]).max(axis=1)) < 1e-9  # a state of round 1's closed loop
    assert not np.allclose(s2[0], sb2[0])
    assert np.allclose(s2[1], sb2[1])  # the second from the box, as without the option


def test_disagreement_weighted_starts_come_from_the_closed_loop_where_the_members_differ(tmp_path):
    """start_weights: disagreement with two members: every start of round 2 is a state of round 1's
    closed loop; drawn for many episodes, the starts' spread is above the closed loop's mean spread
    (weights proportional to it), and uniform starts' is not."""
    from dataclasses import replace

    from snocp.model import members as members_mod
    from snocp.runs.round_episodes import closed_loop_starts

    cfg = agg_config(rounds=2, episodes=3, closed_loop_starts=1.0, start_weights="disagreement")
    cfg["train"].update(members=2, epochs=10)
    cfg["data"].update(trajectories=30)
    problem = load_problem(write_problem(tmp_path / "d.yaml", cfg))
    art = build(problem, tmp_path / "r", progress=False)
    cache = tmp_path / "r" / "cache"
    r1, r2 = (dataset_mod.load(cache / f"round-{m['hash']}.npz") for m in art.rounds)
    for s in _starts(r2):
        assert np.min(np.abs(r1.x - s).max(axis=1)) < 1e-9
    model = train_mod.load_checkpoint(cache / f"round-{art.rounds[0]['hash']}.pt")  # collected round 2
    spread = members_mod.disagreement(model, r1.x, r1.u, r1.xdot.std(axis=0))
    setup = [(None, None, k) for k in range(r1.samples // 2)]

    def mean_spread(p) -> float:
        picked = closed_loop_starts(p, 2, setup, r1, model)
        rows = [int(np.argmin(np.abs(r1.x - x0).max(axis=1))) for x0, _, _ in picked]
        return float(np.mean(spread[rows]))

    uniform = replace(
        problem, data=replace(problem.data, aggregation=replace(problem.data.aggregation, start_weights="uniform"))
    )
    assert mean_spread(problem) > 1.05 * spread.mean()
    assert mean_spread(uniform) < mean_spread(problem)
