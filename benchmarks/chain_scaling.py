"""Scaling with the state dimension: an N-link planar chain in PyBullet (state 2N, control N).

For N in {2, 4, 6, 8, 10}: collects random-torque data on ``snocp/ChainArm-v0`` (TRAJECTORIES
rollouts of MAX_STEPS steps from starts within +-1.5 rad, +-1 rad/s), trains a control-affine
structured model (HIDDEN, EPOCHS, with ``train.normalize_loss``), and runs seeded reaching
episodes in one process (starts and goals within +-REACH rad; success: within 0.05 rad and
0.1 rad/s of the goal in every joint at the end), printing success, step and solver times and
the ratio to structured. ``structured`` and ``autodiff_sqp`` run every episode; IPOPT with the
exact Hessian (``autodiff``) is timed on the first ``--nlp-steps`` steps of episode 0 beside
structured (at N = 8 one of its steps takes seconds). The problem is the arm's
(``problems/arm_reach.yaml``) with every per-joint entry repeated N times, except for what a
long chain needs to stay controllable:

- joint i (counted from the base) drives the k = N - i outer links, whose inertia grows like
  k^3, so its torque limit is ``TAU * max(1, (k / 2)^2)`` (1.5 N m for the two outer joints);
- every joint has viscous friction ``tau_i / V_TERMINAL`` (terminal speed 3 rad/s), so random
  torques do not spin the light outer links up to the speed limit; ``SUBSTEPS`` physics steps
  per env step keep the explicit friction stable;
- the torque weights in R are divided by (tau_i / TAU)^2, so every joint's full torque costs the
  same;
- the loss is normalised per entry of xdot (angle rates ~1, accelerations ~30: unnormalised, the
  rates were fit to 11-18 % error and the 6-link episodes failed).

For N = 6, 8 and 10 the problem is the shipped file ``problems/chain<N>_reach.yaml`` (the same
settings, written out, plus what those sizes need: ``data.aggregation``, see docs/high-dimensional.md);
``--trajectories``, ``--epochs`` and ``--hold-steps`` override the file only when given.
``--random-only`` drops the files' ``data.aggregation`` and spends its sample budget on random
rollouts instead (``equal_budget``): what aggregation buys at the same number of samples.

    python benchmarks/chain_scaling.py [--links 2 4 6 8 10] [--episodes 2] [--steps 100] [--nlp-steps 10]
                                       [--random-only]

``--step-time`` trains nothing: the structured mode's MPC step against N (default 6 8 10 14) on
an untrained network of one width for every N (``--width``, ``--members``, default the 10-link
file's export: its 3 members of 128 folded into one net 384 wide), whose A, B are the chain's true Jacobian at
the goal plus a small random dependence on x (``untrained_net``). The MPC runs in closed loop on
that net itself (no plant, no model error) from the episodes' starts to their goals, in this
process. The problem is the file's for N = 6, 8, 10, else the arm's N-fold one with the 10-link
file's ``structured`` section (and the substeps its plant needs, ``stable_substeps``). Prints the
step time's median and p90 per N and the power law t ~ N^p fitted on the medians
(docs/performance.md, "Step time against the state size"):

    python benchmarks/chain_scaling.py --step-time [--links 6 8 10 14] [--episodes 3] [--steps 100]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from snocp.problem import load_problem, resolve_plant
from snocp.runs.solve import solve

try:
    from _table import modes_arg, print_header, print_mode_rows, save_sweep  # run as a script
except ImportError:  # pragma: no cover
    from benchmarks._table import modes_arg, print_header, print_mode_rows, save_sweep


TAU, V_TERMINAL, SUBSTEPS = 1.5, 3.0, 20
TRAJECTORIES, MAX_STEPS, EPOCHS, HIDDEN = 600, 200, 150, (128, 128)
REACH = 0.5  # rad: starts and goal angles drawn in [-REACH, REACH] per joint
HOLD_STEPS = 1  # each random torque is held this many env steps (data.hold_steps)
ROOT = Path(__file__).resolve().parents[1]
FILES = {n: ROOT / "problems" / f"chain{n}_reach.yaml" for n in (6, 8, 10)}  # the shipped chain problems


def torque_limits(n: int) -> tuple:
    """Per-joint torque limits, base joint first: TAU * max(1, (k / 2)^2) for k outer links."""
    return tuple(TAU * max(1.0, (k / 2.0) ** 2) for k in range(n, 0, -1))


def chain_problem(
    base,
    n: int,
    episodes: int,
    steps: int,
    hold_steps: int = HOLD_STEPS,
    trajectories: int = TRAJECTORIES,
    epochs: int = EPOCHS,
):
    tile = lambda pair: tuple(pair) * n  # noqa: E731  (per joint: angle, speed)
    tau = torque_limits(n)
    env = replace(
        base.env,
        id="snocp/ChainArm-v0",
        kwargs={
            "n_links": n,
            "substeps": SUBSTEPS,
            "max_torque": list(tau),
            "joint_damping": [t / V_TERMINAL for t in tau],
            "max_speed": 10.0,
            "max_angle": 3.0,
        },
    )
    data = replace(
        base.data,
        trajectories=trajectories,
        max_steps=MAX_STEPS,
        hold_steps=hold_steps,
        start_low=tile((-1.5, -1.0)),
        start_high=tile((1.5, 1.0)),
    )
    model = replace(base.model, hidden=HIDDEN)
    train = replace(base.train, epochs=epochs, normalize_loss=True)
    ocp = replace(
        base.ocp,
        Q=tile((10.0, 0.5)),
        Q_terminal=tile((100.0, 10.0)),
        R=tuple(0.1 / (t / TAU) ** 2 for t in tau),
        x_lower=tile((-2.9, -8.0)),
        x_upper=tile((2.9, 8.0)),
        u_lower=tuple(-t for t in tau),
        u_upper=tau,
    )
    angles = tuple(range(0, 2 * n, 2))
    task = replace(base.task, goal_state=(0.0,) * (2 * n), goal_indices=angles, angle_indices=angles)
    ev = replace(
        base.evaluation,
        episodes=episodes,
        steps=steps,
        start_low=tile((-REACH, -0.5)),
        start_high=tile((REACH, 0.5)),
        goal_low=(-REACH,) * n,
        goal_high=(REACH,) * n,
        success=replace(base.evaluation.success, tolerance=tile((0.05, 0.1))),
    )
    return replace(
        base, name=f"chain_{n}", env=env, data=data, model=model, train=train, ocp=ocp, task=task, evaluation=ev
    )


def equal_budget(problem):
    """The problem without ``data.aggregation``, its closed-loop samples spent on random rollouts
    instead: rounds x episodes x steps more samples (one more batch of episodes with ``select:
    best``, whose plant steps measure the last model), in rollouts of ``data.max_steps`` (an upper
    bound: a rollout that terminates early gives fewer)."""
    agg = problem.data.aggregation
    if agg is None:
        return problem
    batches = agg.rounds + (agg.select == "best")
    extra = batches * agg.episodes * (agg.steps or problem.evaluation.steps)
    data = replace(
        problem.data,
        aggregation=None,
        trajectories=problem.data.trajectories + math.ceil(extra / problem.data.max_steps),
    )
    return replace(problem, name=f"{problem.name}_random_only", data=data)


def file_problem(
    n: int,
    episodes: int,
    steps: int,
    hold_steps: int | None,
    trajectories: int | None,
    epochs: int | None,
    random_only: bool = False,
):
    """``problems/chain<n>_reach.yaml`` with the benchmark's episodes and steps, and the data and
    training arguments that were given on the command line (None: the file's)."""
    p = load_problem(FILES[n])
    data = replace(
        p.data, **{k: v for k, v in (("hold_steps", hold_steps), ("trajectories", trajectories)) if v is not None}
    )
    train = replace(p.train, epochs=epochs) if epochs is not None else p.train
    if data.aggregation is not None and data.aggregation.steps is None:  # the rounds keep the file's episodes
        data = replace(data, aggregation=replace(data.aggregation, steps=p.evaluation.steps))
    p = replace(p, data=data, train=train, evaluation=replace(p.evaluation, episodes=episodes, steps=steps))
    return equal_budget(p) if random_only else p


def problem_for(base, n: int, episodes: int, steps: int, args):
    """The file's problem for N = 6, 8, 10; the arm's with N-fold entries (``chain_problem``) otherwise."""
    if n in FILES:
        return file_problem(n, episodes, steps, args.hold_steps, args.trajectories, args.epochs, args.random_only)
    return chain_problem(
        base,
        n,
        episodes,
        steps,
        args.hold_steps or HOLD_STEPS,
        args.trajectories or TRAJECTORIES,
        args.epochs or EPOCHS,
    )


def untrained_net(problem, width: int, members: int = 1, seed: int = 0, spread: float = 1e-3):
    """A control-affine structured net of two hidden layers ``width`` wide for ``problem``'s
    chain, trained on nothing: the last layers' biases are the true A, B at the goal (u = 0) of
    the plant's step over dt as xdot (what the data's xdot, and so a trained model, is) and their
    weights ``spread`` times that scale, so A(x), B(x) vary a little with x. Every layer has its
    full size, and the hidden-to-hidden layer is block diagonal in ``members`` blocks as the fold
    of ``train.members`` fits is (snocp.model.members), so a pass costs what a trained net's does."""
    from snocp.control.factory import true_dynamics
    from snocp.model.export import NetWeights

    nx, nu = problem.nx, problem.nu
    _, A0, B0 = (
        np.array(v, dtype=float)
        for v in _tangent(true_dynamics(problem, problem.env.dt))(
            np.array(problem.task.goal_state, float), np.zeros(nu)
        )
    )
    rng = np.random.default_rng(seed)

    def subnet(M: np.ndarray) -> tuple:
        sizes = [nx, width, width]
        hidden = [(rng.normal(size=(o, i)) / np.sqrt(i), np.zeros(o)) for i, o in zip(sizes[:-1], sizes[1:])]
        block = np.kron(np.eye(members), np.ones((width // members, width // members)))
        hidden[1] = (hidden[1][0] * block * np.sqrt(members), hidden[1][1])  # each member's own 128 inputs
        scale = spread * max(float(np.max(np.abs(M))), 1.0) / np.sqrt(width)
        return (*hidden, (scale * rng.normal(size=(M.size, width)), M.ravel()))  # row-major, as torch's

    return NetWeights(nx, nu, subnet(A0), subnet(B0), "tanh", (0.0,) * nx, True)


def _tangent(f):
    from snocp.model.export import tangent_function

    return tangent_function(f)


def stable_substeps(problem):
    """The problem with ``env.kwargs.substeps`` doubled until the plant's step over dt is stable
    at the goal (|eig(I + dt A)| <= 1): the 14-link chain's step blows up at 20 and 40 substeps."""
    from snocp.control.factory import true_dynamics

    while True:
        x, u = np.array(problem.task.goal_state, float), np.zeros(problem.nu)
        A = np.array(_tangent(true_dynamics(problem, problem.env.dt))(x, u)[1], float)
        if np.max(np.abs(np.linalg.eigvals(np.eye(problem.nx) + problem.env.dt * A))) <= 1 + 1e-9:
            return problem
        kwargs = {**problem.env.kwargs, "substeps": 2 * problem.env.kwargs["substeps"]}
        problem = resolve_plant(replace(problem, env=replace(problem.env, kwargs=kwargs)))


def step_time(problem, width: int, members: int = 1) -> dict:
    """The structured mode's step times (ms) on ``untrained_net``, in closed loop on that net
    itself (x+ = x + dt f(x, u): the MPC's own model, so no plant and no model error) from the
    problem's episodes' starts to their goals."""
    from snocp.control.factory import make_mpc
    from snocp.model import export
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup

    net = untrained_net(problem, width, members)
    f = export.ab_function(net)
    with tempfile.TemporaryDirectory() as tmp:
        export.export_all(net, tmp)
        export.save_weights(net, Path(tmp) / export.WEIGHTS_FILE)
        ctrl = Controller(problem, make_mpc(problem, Path(tmp), "structured"), "structured")
    records, reached = [], 0
    tol = np.array(problem.evaluation.success.tolerance, float)
    for x0, goal, _ in episode_setup(problem):
        ctrl.reset(goal)
        x = np.array(x0, float)
        for _ in range(problem.evaluation.steps):
            u = ctrl(x).astype(float)
            A, B = (np.array(m) for m in f(x, u))
            x = x + problem.env.dt * (A @ x + B @ u)
        records += ctrl.records
        reached += bool(np.all(np.abs(x - ctrl.goal) <= tol))
    step = np.array([r.step_time for r in records]) * 1e3
    return {
        "steps": len(records),
        "median": float(np.median(step)),
        "p90": float(np.percentile(step, 90)),
        "solver": float(np.median([r.solver_time for r in records]) * 1e3),
        "qp_iterations": float(np.median([r.iterations for r in records])),
        "reached": reached,
    }


def power_law(ns, ts) -> tuple[float, float]:
    """(p, c) of the least-squares fit log t = p log N + log c."""
    p, logc = np.polyfit(np.log(ns), np.log(ts), 1)
    return float(p), float(np.exp(logc))


def step_time_table(links: list[int], episodes: int, steps: int, width: int, members: int | None) -> None:
    """``--step-time``: the table of the structured step against N and the fitted power law."""
    chain10 = load_problem(FILES[10])
    structured = chain10.structured
    members = chain10.train.members if members is None else members
    if width % members:
        raise SystemExit(f"--width {width} is not a multiple of --members {members}")
    base = load_problem(ROOT / "problems" / "arm_reach.yaml")
    print(
        f"structured step on an untrained net {width} wide in {members} members (untrained_net), "
        f"{episodes} x {steps} steps per N"
    )
    cells = [
        "links N",
        "state 2N",
        "control N",
        "step ms median",
        "step ms p90",
        "QP ms median",
        "QP iterations median",
    ]
    print("| " + " | ".join([*cells, "goal reached"]) + " |")
    print("|---" * (len(cells) + 1) + "|")
    medians, qp = [], []
    for n in links:
        if n in FILES:
            problem = file_problem(n, episodes, steps, None, None, None)
        else:
            problem = resolve_plant(replace(chain_problem(base, n, episodes, steps), structured=structured))
            problem = stable_substeps(problem)
        t = step_time(problem, width, members)
        medians.append(t["median"])
        qp.append(t["solver"])
        print(
            f"| {n} | {2 * n} | {n} | {t['median']:.2f} | {t['p90']:.2f} | {t['solver']:.2f} | "
            f"{t['qp_iterations']:.0f} | {t['reached']}/{episodes} |",
            flush=True,
        )
    if len(links) > 1:
        p, c = power_law(links, medians)
        p_qp = power_law(links, qp)[0]
        p_rest = power_law(links, [t - q for t, q in zip(medians, qp)])[0]
        print(
            f"power law on the medians: t = {c:.3g} ms * N^{p:.2f} (the QP's N^{p_qp:.2f}, the rest's N^{p_rest:.2f})"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--problem", default="problems/arm_reach.yaml")
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--links", type=int, nargs="+", default=None, help="default 2 4 6 8 10 (--step-time: 6 8 10 14)")
    ap.add_argument(
        "--step-time",
        action="store_true",
        help="the structured step against N on untrained nets (no data, no training), and its power law",
    )
    ap.add_argument("--width", type=int, default=384, help="--step-time: the net's hidden width (default 384)")
    ap.add_argument(
        "--members",
        type=int,
        default=None,
        help="--step-time: the fits folded into the net (default: the 10-link file's train.members)",
    )
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument(
        "--modes",
        type=modes_arg,
        default=modes_arg("structured,autodiff_sqp"),
        help="modes run on every episode, structured first (default structured,autodiff_sqp)",
    )
    ap.add_argument(
        "--hold-steps",
        type=int,
        default=None,
        help=f"data.hold_steps of the chain problems (default: the file's; {HOLD_STEPS} for N = 2, 4)",
    )
    ap.add_argument(
        "--trajectories",
        type=int,
        default=None,
        help=f"random-torque rollouts per N (default: the file's; {TRAJECTORIES} for N = 2, 4)",
    )
    ap.add_argument("--epochs", type=int, default=None, help=f"default: the file's; {EPOCHS} for N = 2, 4")
    ap.add_argument(
        "--random-only",
        action="store_true",
        help="N = 6, 8, 10: no data.aggregation, its sample budget as random rollouts (equal_budget)",
    )
    ap.add_argument(
        "--nlp-steps",
        type=int,
        default=10,
        help="IPOPT on the full NLP (autodiff) is timed on the first K steps of episode 0 only, "
        "next to structured on the same steps (0: skip)",
    )
    args = ap.parse_args()
    if args.step_time:
        step_time_table(args.links or [6, 8, 10, 14], args.episodes, args.steps, args.width, args.members)
        return
    args.links = args.links or [2, 4, 6, 8, 10]
    base = load_problem(args.problem)
    print_header(["links N", "state 2N", "episodes x steps"], "val loss")
    points = []
    for n in args.links:
        problem = problem_for(base, n, args.episodes, args.steps, args)
        res = solve(problem, args.results_dir, progress=True, workers=1, modes=args.modes)
        points += [(2 * n, r) for r in print_mode_rows([n, 2 * n, f"{args.episodes} x {args.steps}"], res)]
        if args.nlp_steps > 0:
            # A step of IPOPT with the exact Hessian costs seconds at N >= 8: time it, and
            # structured beside it, on a short stretch (its success column is not a result).
            short = replace(problem_for(base, n, 1, args.nlp_steps, args), name=f"{problem.name}_nlp")
            res = solve(short, args.results_dir, progress=True, workers=1, modes=("structured", "autodiff"))
            rows = print_mode_rows([n, 2 * n, f"1 x {args.nlp_steps}"], res, success=False)
            points += [(2 * n, r) for r in rows if r["mode"] != "structured"]
    save_sweep("chain_scaling", "state dimension 2N", points, args.results_dir)


if __name__ == "__main__":
    main()
