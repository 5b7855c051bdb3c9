"""Which part of a chain model's one-step error the closed loop sees: the drift f(x, 0) or the
torques' part f(x, u) - f(x, 0), each against the chain's true one-step response (its equations
integrated over the env step in the env's substeps, as PyBullet steps them).

On two sets of states: the structured closed loop of the last ``snocp solve`` (its
``steps.csv``), and samples of the random-torque training data. Per set, medians over the
samples of the acceleration rows' error norm (rad/s^2): the total, the drift's, the torques';
and the true accelerations' norms. Then the model's acceleration at rest (the closed loop's
angles, zero rates and torques), where the chain's true response is exactly zero (no gravity, no
springs), and whether the members (``train.members``) share the error: the cosine between their
errors and their disagreement against the error of their mean.

    snocp solve problems/chain10_reach.yaml --workers 1     # writes the closed loop's steps.csv
    python benchmarks/chain_error_parts.py problems/chain10_reach.yaml [--set FIELD=VALUE ...]

Builds nothing new: the problem's data and model come from the cache (``--results-dir``); the
closed loop's transitions are ``snocp analyze``'s (``snocp.runs.analysis.sets.transitions``).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
import torch

from snocp.data import dataset as dataset_mod
from snocp.model import members as members_mod
from snocp.model import train as train_mod
from snocp.plants.envs.chain_arm import accelerations
from snocp.problem import load_problem
from snocp.runs.analysis.sets import transitions
from snocp.runs.pipeline import build


def true_step(kwargs: dict, dt: float):
    """(x, u) -> the chain's rate change over one env step / dt, in its substeps."""
    n, substeps = int(kwargs["n_links"]), int(kwargs.get("substeps", 1))
    acc = accelerations(n, kwargs.get("joint_damping", 0.0))
    h = dt / substeps

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        q, qd = x[0::2].copy(), x[1::2].copy()
        qd0 = qd.copy()
        for _ in range(substeps):
            qd = qd + h * np.asarray(acc(q, qd, u)).ravel()
            q = q + h * qd
        return (qd - qd0) / dt

    return step


def med(a: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(a, axis=1)))


def parts(model, step, x: np.ndarray, u: np.ndarray) -> dict:
    """The median error norms of the acceleration rows: total, drift, torques; the truth's norms."""
    true_u = np.array([step(xi, ui) for xi, ui in zip(x, u)])
    true_0 = np.array([step(xi, 0 * ui) for xi, ui in zip(x, u)])
    with torch.no_grad():
        f_u = model(torch.from_numpy(x), torch.from_numpy(u)).numpy()[:, 1::2]
        f_0 = model(torch.from_numpy(x), torch.zeros_like(torch.from_numpy(u))).numpy()[:, 1::2]
    return {
        "total": med(f_u - true_u),
        "drift": med(f_0 - true_0),
        "torques": med((f_u - f_0) - (true_u - true_0)),
        "true total": med(true_u),
        "true drift": med(true_0),
        "true torques": med(true_u - true_0),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem")
    ap.add_argument("--set", dest="settings", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--every", type=int, default=4, help="every k-th closed-loop step (default 4)")
    ap.add_argument("--samples", type=int, default=300, help="training samples drawn (default 300)")
    a = ap.parse_args()
    p = load_problem(a.problem, settings=tuple(a.settings))
    art = build(p, a.results_dir, progress=False)
    model = train_mod.build_model(art.checkpoint)
    step = true_step(p.env.kwargs, p.env.dt)
    nu = art.checkpoint["nu"]
    x, u, y, notes = transitions(p, Path(a.results_dir))
    if x is None:
        raise SystemExit(f"{a.problem}: {notes[0]}")
    data = dataset_mod.load(art.data_path)
    pick = np.random.default_rng(0).choice(len(data.x), min(a.samples, len(data.x)), replace=False)
    sets = {
        "closed loop": (x[:: a.every], u[:: a.every]),
        "training data": (data.x[pick].astype(np.float64), data.u[pick].astype(np.float64)),
    }
    print(f"{a.problem}: model {p.name} {art.checkpoint['hash']}; one-step acceleration error norms, median (rad/s^2)")
    print("| states | total | drift f(x,0) | torques' part | true total | true drift | true torques' part |")
    print("|---|---|---|---|---|---|---|")
    for name, (xs, us) in sets.items():
        r = parts(model, step, xs, us)
        print(f"| {name} ({len(xs)}) | " + " | ".join(f"{v:.3g}" for v in r.values()) + " |")
    rest = x.copy()
    rest[:, 1::2] = 0
    with torch.no_grad():
        at_rest = model(torch.from_numpy(rest), torch.zeros(len(rest), nu, dtype=torch.float64)).numpy()[:, 1::2]
    print(f"at rest (the closed loop's angles, zero rates and torques; true 0): median {med(at_rest):.3g}")
    if art.checkpoint.get("members"):
        xt, ut = torch.from_numpy(x), torch.from_numpy(u)
        with torch.no_grad():
            preds = np.stack([m(xt, ut).numpy()[:, 1::2] for m in members_mod.member_models(art.checkpoint)])
        errors = preds - y[None, :, 1::2]
        cos = [
            float(np.sum(errors[i] * errors[j]) / np.sqrt(np.sum(errors[i] ** 2) * np.sum(errors[j] ** 2)))
            for i, j in itertools.combinations(range(len(preds)), 2)
        ]
        with torch.no_grad():
            mean_err = model(torch.from_numpy(x), torch.from_numpy(u)).numpy()[:, 1::2] - y[:, 1::2]
        spread = np.linalg.norm(preds.std(axis=0), axis=1)
        print(
            f"members along the closed loop: error cosines {', '.join(f'{c:.2f}' for c in cos)}; "
            f"disagreement median {np.median(spread):.3g} against the mean's error {med(mean_err):.3g} "
            f"(correlation {np.corrcoef(spread, np.linalg.norm(mean_err, axis=1))[0, 1]:.2f})"
        )


if __name__ == "__main__":
    main()
