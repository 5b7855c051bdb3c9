"""How little full torque moves a chain in its weakest direction, on the true chain and on the
learned model, against the learned drift the controller must cancel there.

At each episode's goal (at rest), the acceleration per unit of each joint's torque limit: on the
chain's equations dqdd/dtau = M(q)^-1 times the limits, on the learned model the rate rows of
df/du times the limits (exact for ``model.control_affine``). The smallest singular value of each
is the acceleration that full torque gives in the weakest direction (turning the chain as one
body). Beside it the learned acceleration at rest at the goal (zero rates and torques, where the
true chain stays at rest), in norm and along the true weakest direction.

With ``--sweep`` (a ``snocp sweep`` JSON of the same seed and episodes) it also ranks the
episodes by what their move asks of each direction, the minimum-jerk time sqrt(5.77 |c_i| / s_i)
of the move's component c_i along direction i of singular value s_i, and counts the misses among
the most demanding.

    python benchmarks/chain_weak_direction.py problems/chain10_reach.yaml --seed 9000 --episodes 100 \\
        [--sweep results/sweeps/chain10_reach-seed9000-100.json] [--set FIELD=VALUE ...]

Builds nothing new when the problem's model is in the cache (``--results-dir``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from snocp.model import train as train_mod
from snocp.plants.envs.chain_arm import accelerations
from snocp.problem import load_problem
from snocp.runs.controller import goal_state
from snocp.runs.episode import episode_setup
from snocp.runs.pipeline import build

MIN_JERK_PEAK = 5.77  # peak acceleration of a minimum-jerk move of length c in time T: 5.77 c / T^2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem")
    ap.add_argument("--seed", type=int, required=True, help="the episodes' seed")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--sweep", help="a snocp sweep JSON of the same seed and episodes: rank its misses")
    ap.add_argument("--set", dest="settings", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--results-dir", default="results")
    a = ap.parse_args()
    p = load_problem(a.problem, settings=(f"evaluation.seed={a.seed}", *a.settings))
    art = build(p, a.results_dir, progress=False)
    model = train_mod.build_model(art.checkpoint)
    n, nu = int(p.env.kwargs["n_links"]), p.nu
    limits = np.asarray(p.ocp.u_upper, float)
    qdd = accelerations(n, p.env.kwargs.get("joint_damping", 0.0))
    true_s, learned_s, drift, drift_weak, demand = [], [], [], [], []
    for x0, goal, _ in episode_setup(p, a.episodes):
        g = goal_state(p, goal)
        q = g[0::2]
        free = np.asarray(qdd(q, np.zeros(n), np.zeros(n))).ravel()
        J = np.stack([np.asarray(qdd(q, np.zeros(n), np.eye(n)[j])).ravel() - free for j in range(n)], axis=1)
        U, S, _ = np.linalg.svd(J * limits[None, :])
        X = torch.from_numpy(np.tile(g, (nu + 1, 1)))
        with torch.no_grad():
            F = model(X, torch.from_numpy(np.vstack([np.zeros(nu), np.diag(limits)]))).numpy()[:, 1::2]
        learned_s.append(np.linalg.svd((F[1:] - F[0]).T, compute_uv=False)[-1])
        true_s.append(S[-1])
        drift.append(np.linalg.norm(F[0]))
        drift_weak.append(abs(U[:, -1] @ F[0]))
        c = U.T @ (g[0::2] - x0[0::2])
        demand.append(float(np.max(np.sqrt(MIN_JERK_PEAK * np.abs(c) / S))))
    ts, ls = np.median(true_s), np.median(learned_s)
    print(f"{a.problem}: model {art.checkpoint['hash']}, {a.episodes} goals of seed {a.seed}; medians (rad/s^2)")
    print(f"full torque in the weakest direction: true {ts:.3g}, learned {ls:.3g} ({ls / ts:.2f} x the truth)")
    print(
        f"learned acceleration at rest at the goal (true 0): norm {np.median(drift):.3g}, along the true "
        f"weakest direction {np.median(drift_weak):.3g} ({np.median(np.array(drift_weak) / np.array(true_s)):.2g} x "
        "what full torque gives there)"
    )
    if a.sweep:
        with open(a.sweep) as fh:
            records = next(iter(json.load(fh)["episode_records"].values()))
        missed = np.array([not r["success"] for r in records[: a.episodes]])
        demand_arr = np.array(demand[: len(missed)])
        top = np.argsort(-demand_arr)[: max(1, len(missed) // 5)]
        print(
            f"minimum-jerk time the move asks of its most demanding direction: misses median "
            f"{np.median(demand_arr[missed]):.2f} s, successes {np.median(demand_arr[~missed]):.2f} s; "
            f"misses among the {len(top)} most demanding: {int(missed[top].sum())} of {int(missed.sum())}"
        )


if __name__ == "__main__":
    main()
