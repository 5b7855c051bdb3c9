"""Can the N-link chain reach each episode's goal at rest in the episode's time, within its torque
limits (or a fraction of them)? A question about the task, not the controller: if no trajectory
exists, no controller reaches the goal.

For each held-out episode (the problem's ``evaluation`` section with ``--seed``), one NLP over
the whole episode: the joint angles q, rates qd and accelerations qdd at every step are the
variables, the plant's semi-implicit Euler links them (qd' = qd + dt qdd, q' = q + dt qd', one
step per env step instead of the env's substeps), the torques are the inverse dynamics
tau = M(q) qdd + c(q, qd) + D qd (``snocp.plants.envs.chain_arm.inverse_dynamics``, no linear
solve), constant over an env step and bounded by ``--torque-scale`` times ``ocp.u_lower`` /
``ocp.u_upper``; the start is the episode's, the end is the goal at rest, and the angles and
rates keep to ``ocp.x_lower`` / ``ocp.x_upper``. IPOPT minimises the squared torques (scaled to
their limits, weight 1e-3) from a minimum-jerk guess.

A feasible point (constraint violation at most 1e-5) means the goal is reachable, up to the
coarser integrator; "nearly" (at most 1e-3) that IPOPT stopped close to one within ``--max-iter``
iterations; none found is evidence, not proof, that the goal is out of reach. A goal reachable at
one torque scale is reachable at every larger one, whatever IPOPT's verdict there. With
``--path SECONDS`` it prints instead the peak torques of the minimum-jerk path of
``ocp.approach_time`` to each goal in that time.

    python benchmarks/chain_reach.py problems/chain10_reach.yaml --seed 9000 --episodes 40 \\
        --only 14,19,31,33,34,35 --torque-scale 1.0,0.5     # about 3 min an episode and scale
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import casadi as ca
import numpy as np

from snocp.control.approach import minimum_jerk
from snocp.plants.envs.chain_arm import inverse_dynamics
from snocp.problem import load_problem
from snocp.runs.episode import episode_setup


def reach_nlp(problem, steps: int, torque_scale: float, max_iter: int):
    """solve(x0, goal angles) -> (verdict, constraint violation, peak |tau| / limit per joint)."""
    n, dt, kw, o = problem.nu, problem.env.dt, problem.env.kwargs, problem.ocp
    tau_of = inverse_dynamics(n, kw.get("joint_damping", 0.0)).map(steps)
    u_max = np.minimum(-np.array(o.u_lower), np.array(o.u_upper)) * torque_scale
    x_hi = np.minimum(-np.array(o.x_lower), np.array(o.x_upper))
    opti = ca.Opti()
    q, qd, qdd = opti.variable(n, steps + 1), opti.variable(n, steps + 1), opti.variable(n, steps)
    start, goal = opti.parameter(2 * n), opti.parameter(n)
    tau = tau_of(q[:, :-1], qd[:, :-1], qdd) / u_max[:, None]
    opti.subject_to(q[:, 0] == start[0::2])
    opti.subject_to(qd[:, 0] == start[1::2])
    opti.subject_to(qd[:, 1:] == qd[:, :-1] + dt * qdd)
    opti.subject_to(q[:, 1:] == q[:, :-1] + dt * qd[:, 1:])
    opti.subject_to(q[:, -1] == goal)
    opti.subject_to(qd[:, -1] == 0)
    opti.subject_to(opti.bounded(-1, tau, 1))
    opti.subject_to(opti.bounded(-x_hi[0::2, None], q, x_hi[0::2, None]))
    opti.subject_to(opti.bounded(-x_hi[1::2, None], qd, x_hi[1::2, None]))
    opti.minimize(1e-3 * ca.sumsqr(tau))
    opti.solver(
        "ipopt",
        {"print_time": False},
        {"print_level": 0, "max_iter": max_iter, "tol": 1e-6, "mu_strategy": "adaptive", "sb": "yes"},
    )

    def solve(x0: np.ndarray, g: np.ndarray) -> tuple[str, float, np.ndarray]:
        s = np.linspace(0.0, 1.0, steps + 1)[:, None]
        q_guess = x0[0::2] + (g - x0[0::2]) * minimum_jerk(s)
        qd_guess = np.vstack([x0[1::2], np.diff(q_guess, axis=0) / dt])
        opti.set_value(start, x0)
        opti.set_value(goal, g)
        opti.set_initial(q, q_guess.T)
        opti.set_initial(qd, qd_guess.T)
        opti.set_initial(qdd, (np.diff(qd_guess, axis=0) / dt).T)
        try:
            sol = opti.solve()
            return "reachable", 0.0, np.abs(sol.value(tau)).max(axis=1)
        except RuntimeError:
            violation = float(min(opti.stats()["iterations"]["inf_pr"]))
            peak = np.abs(opti.debug.value(tau)).max(axis=1)
            verdict = "reachable" if violation <= 1e-5 else "nearly" if violation <= 1e-3 else "no feasible point found"
            return verdict, violation, peak

    return solve


def path_torques(problem, seconds: float, samples: int = 201):
    """(x0, goal angles) -> peak |tau| / limit per joint along ``ocp.approach_time``'s minimum-jerk
    path from x0's angles to the goal in ``seconds`` (its rates and accelerations the path's own)."""
    n, kw, o = problem.nu, problem.env.kwargs, problem.ocp
    tau_of = inverse_dynamics(n, kw.get("joint_damping", 0.0)).map(samples)
    u_max = np.minimum(-np.array(o.u_lower), np.array(o.u_upper))
    t = np.linspace(0.0, 1.0, samples)[:, None]
    s = minimum_jerk(t)
    s_dot = (30 * t**2 - 60 * t**3 + 30 * t**4) / seconds
    s_ddot = (60 * t - 180 * t**2 + 120 * t**3) / seconds**2

    def peak(x0: np.ndarray, g: np.ndarray) -> np.ndarray:
        dq = g - x0[0::2]
        tau = np.array(tau_of((x0[0::2] + dq * s).T, (dq * s_dot).T, (dq * s_ddot).T))
        return np.abs(tau / u_max[:, None]).max(axis=1)

    return peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem")
    ap.add_argument("--seed", type=int, default=None, help="the episodes' seed (default: the file's)")
    ap.add_argument("--episodes", type=int, default=None, help="episodes of that seed (default: the file's)")
    ap.add_argument("--only", default=None, help="comma-separated episode indices (default: all)")
    ap.add_argument("--torque-scale", default="1.0", help="comma-separated fractions of the torque limits")
    ap.add_argument("--steps", type=int, default=None, help="env steps to the goal (default: evaluation.steps)")
    ap.add_argument("--max-iter", type=int, default=80)
    ap.add_argument(
        "--path",
        type=float,
        default=None,
        metavar="SECONDS",
        help="instead: the torques of the minimum-jerk path to each goal in SECONDS (no NLP)",
    )
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    args = ap.parse_args()
    p = load_problem(args.problem, settings=tuple(args.set))
    ev = p.evaluation
    p = replace(
        p,
        evaluation=replace(
            ev,
            seed=ev.seed if args.seed is None else args.seed,
            episodes=ev.episodes if args.episodes is None else args.episodes,
        ),
    )
    only = None if args.only is None else {int(i) for i in args.only.split(",")}
    scales = [float(k) for k in args.torque_scale.split(",")]
    if p.env.id != "snocp/ChainArm-v0":
        raise SystemExit(f"{args.problem}: env.id: expected snocp/ChainArm-v0 (its equations), got {p.env.id}")
    goals = p.task.goal_indices
    if list(goals) != list(range(0, p.nx, 2)):
        raise SystemExit(f"{args.problem}: task.goal_indices: expected every joint angle, got {list(goals)}")
    found = {k: 0 for k in scales}
    tried = 0
    if args.path is not None:
        peak = path_torques(p, args.path)
        setup = enumerate(episode_setup(p))
        peaks = {i: peak(np.asarray(x0, float), np.asarray(g, float)).max() for i, (x0, g, _) in setup}
        if only is not None:
            peaks = {i: v for i, v in peaks.items() if i in only}
        for i, v in sorted(peaks.items(), key=lambda kv: -kv[1]):
            print(f"episode {i:3d}  the {args.path} s minimum-jerk path's peak |tau|/limit {v:.2f}")
        values = np.array(list(peaks.values()))
        print(f"median {np.median(values):.2f}; above the limits on {int((values > 1).sum())}/{len(values)} episodes")
        return
    steps = args.steps or ev.steps
    print(f"{p.name}: seed {p.evaluation.seed}, {steps} steps of {p.env.dt} s to the goal at rest")
    solvers = {k: reach_nlp(p, steps, k, args.max_iter) for k in scales}
    for i, (x0, g, _) in enumerate(episode_setup(p)):
        if only is not None and i not in only:
            continue
        tried += 1
        for k in scales:
            t = time.perf_counter()
            verdict, violation, peak = solvers[k](np.asarray(x0, float), np.asarray(g, float))
            found[k] += verdict == "reachable"
            print(
                f"episode {i:3d}  torque x{k:.2f}  {verdict:24s}"
                f"  violation {violation:.1e}  peak |tau|/limit {peak.max():.2f}  {time.perf_counter() - t:5.1f} s",
                flush=True,
            )
    for k in scales:
        print(f"torque x{k:.2f}: reachable {found[k]}/{tried}")


if __name__ == "__main__":
    main()
