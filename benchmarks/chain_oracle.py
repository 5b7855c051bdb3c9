"""The N-link chain's controller on the exact model: how much of the reaching task the MPC can do
at all, beside what it does on the learned model (is the model or the controller the limit?).

``oracle`` is the problem's structured-section SQP (the same cost, horizon, real-time iteration,
QP solver and offset-free estimate) linearised on the chain's true equations
(``snocp.plants.envs.chain_arm.casadi_step``: the env's substeps of PyBullet's semi-implicit Euler,
chained, with their Jacobians), so its predictions are the plant's to 1e-7. ``structured`` is the
problem's structured mode on its cached (or newly trained) model. Both run the same seeded
episodes: the evaluation's, with ``evaluation.seed`` replaced by each of ``--seeds``.

The substep is JIT-compiled when a C compiler is at hand (2.3 ms per horizon node at N = 10,
against 45 ms interpreted; ``--no-jit`` forces the interpreter).

``--whole-episode`` asks, for each episode the oracle MPC misses, whether the goal can be reached
in the episode's time under the torque limits at all: one plan over the whole episode on the true
equations (the same SQP converged with ``--plan-iterations`` iterations; cost: the file's
Q_terminal x 100 at the episode's end, its R, its Q x 1e-4), applied open loop to PyBullet.

With ``ocp.plan`` in the file, or ``--plan`` (:func:`reach_plan`: the reachability weights below,
once per episode), both controllers plan each episode first (the oracle on the true equations,
the learned mode on its model) and then track the plan.

``--lqr-terminal`` gives both controllers ``ocp.Q_terminal: lqr`` (the oracle's P from the true
equations, the learned mode's from the learned model), the model left as trained.

``--ramp S`` gives both controllers a reference instead of the goal alone: each joint's quintic
from its start angle and speed to the goal at rest in S steps (the goal held after), the speeds
its derivative, so that all joints move in step without a model-based plan.

``--rest-free plan|both`` gives the learned controller's planner (``plan``, with ``--plan``) or its
planner and tracker (``both``) the learned model with its drift at rest taken out: f(x, u) -
f(x_r, 0), x_r = x with its speeds zeroed (the chain at rest stays at rest), in structured form
(A(x) - A(x_r) on the angle columns, B(x)). It removes the spring of the learned A at rest
(``--jacobians``) without retraining.

``--cross-plan`` (with the plan of ``--plan``) asks why the learned model's plan does not lift the
success as the exact plan does. For each episode both models plan it (the reachability weights);
it prints each plan's joint speeds and the learned model's one-step error along it (the RMS of
its xdot error over the plan's nodes, each entry divided by its standard deviation on the
training data, as the loss weighs it; the same on 300 random training samples for scale), then
runs the learned tracker on the exact plan.

``--hybrid CODES`` asks which part of the learned model keeps its tracker off the exact plan: the
tracker (the oracle's SQP) on the exact plan of each episode, its derivatives' function built from
f, df/dx and df/du each taken from the true equations (t) or the learned model's structured export
(l), one run per code: ``ttt`` is the oracle, ``lll`` the learned mode, ``ttl`` the true
equations with the learned B alone (``--hybrid ttt lll ttl tlt ltt``).

``--jacobians`` prints, before the episodes, how well the learned model's derivatives match the
true ones where the reaching ends: at rest (zero rates, zero torques) at the goal state and at
random angles of the goal box, where the true d(accelerations)/d(angles) is exactly zero; and
the weakest direction of the torques, the smallest singular value of B's acceleration rows times
diag(u_max) (the acceleration full torque gives where it gives the least), learned and true.

    python benchmarks/chain_oracle.py [--problem problems/chain10_reach.yaml] [--seeds 1 2 3] [--episodes 10 20 20]
                                      [--whole-episode] [--plan-iterations 40] [--jacobians] [--lqr-terminal] [--plan]
                                      [--cross-plan] [--ramp S] [--rest-free plan|both]
                                      [--hybrid ttt lll ttl tlt ltt]
"""

from __future__ import annotations

import argparse
import shutil
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from snocp.control.factory import episode_planner, lqr_weight_at_goal, make_mpc, ocp_spec
from snocp.control.mpc import LTVController
from snocp.plants.envs.chain_arm import casadi_step
from snocp.problem import LQR_TERMINAL, PlanConfig, load_problem
from snocp.problem.cost import from_config
from snocp.runs.controller import Controller
from snocp.runs.episode import episode_setup, run_episode
from snocp.runs.pipeline import build

ROOT = Path(__file__).resolve().parents[1]


def exact_tangent(problem, jit: bool) -> ca.Function:
    """(x, u) -> (f, df/dx, df/du) of the plant's one env step written as the OCP's Euler step:
    f = (x_next - x) / dt over the env's substeps, the substeps' Jacobians chained."""
    kw = problem.env.kwargs
    n, dt, substeps = int(kw["n_links"]), problem.env.dt, int(kw.get("substeps", 5))
    sub = casadi_step(n, dt, substeps, kw.get("joint_damping", 0.0))
    if jit:
        x, u = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n)
        sub = ca.Function(
            "chain_substep", [x, u], sub(x, u), {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"]}}
        )
    X, U = ca.MX.sym("x", 2 * n), ca.MX.sym("u", n)
    xk, Jx, Ju = X, ca.MX.eye(2 * n), ca.MX.zeros(2 * n, n)
    for _ in range(substeps):
        xk, a, b = sub(xk, U)
        Jx, Ju = a @ Jx, a @ Ju + b
    return ca.Function(
        "f_tangent", [X, U], [(xk - X) / dt, (Jx - ca.MX.eye(2 * n)) / dt, Ju / dt], ["x", "u"], ["f", "A", "B"]
    )


def oracle_controller(problem, tangent: ca.Function, export_dir) -> LTVController:
    """The file's structured-section SQP on the true equations. With ``ocp.Q_terminal: lqr`` its P
    is the true equations' (the oracle's own model), the learned mode's the learned model's. With
    ``ocp.plan`` it plans the episode on the true equations too (``api.plan_problem``)."""
    mpc = _oracle_sqp(problem, tangent, export_dir)
    if problem.ocp.plan is not None:
        mpc.planner = episode_planner(problem, lambda p: _oracle_sqp(p, tangent, export_dir))
    return mpc


def _oracle_sqp(problem, tangent: ca.Function, export_dir) -> LTVController:
    st = problem.structured
    spec = ocp_spec(problem, export_dir)
    if problem.ocp.Q_terminal == LQR_TERMINAL:
        P = lqr_weight_at_goal(problem, tangent)
        spec = replace(
            spec, Q_terminal=P, cost=from_config(problem.ocp, problem.task, problem.nx, problem.nu, problem.base_dir, P)
        )
    return LTVController(
        spec,
        tangent,
        st.sqp_iterations,
        st.step_tolerance,
        problem.model.state_offset,
        st.first_iterations,
        st.line_search,
        None,
        st.stall_ratio,
        st.fallback_hold,
        st.qp_solver,
        st.qp_options,
        st.fallback_hold_max,
        disturbance_gain=st.disturbance_gain,
        disturbance_indices=st.disturbance_indices,
    )


class PlannedOnce:
    """A controller that plans once, over the whole episode, and then replays the plan open loop."""

    def __init__(self, mpc: LTVController):
        self.mpc = mpc

    def reset(self, goal: np.ndarray) -> None:
        self.mpc.reset(goal)
        self.U, self.k = None, 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.U is None:
            self.mpc(x)
            self.U = self.mpc.memory.plan.U
        u, self.k = self.U[:, min(self.k, self.U.shape[1] - 1)], self.k + 1
        return u

    records = property(lambda self: self.mpc.records)
    consecutive_failures = property(lambda self: 0)
    spec = property(lambda self: self.mpc.spec)


def reach_plan(ocp, iterations: int = 40):
    """``ocp.plan`` with the weights of the reachability test: the stage Q x 1e-4, Q_terminal x 100
    (Q x 100 when it is ``lqr``), R as it is; the whole episode, planned once."""
    terminal = ocp.Q if isinstance(ocp.Q_terminal, str) else ocp.Q_terminal
    return replace(
        ocp,
        plan=PlanConfig(
            iterations=iterations, Q=tuple(1e-4 * np.array(ocp.Q)), Q_terminal=tuple(100.0 * np.array(terminal))
        ),
    )


def whole_episode_planner(problem, tangent: ca.Function, iterations: int) -> PlannedOnce:
    """The reachability test of ``--whole-episode`` (module docstring)."""
    o, st = problem.ocp, problem.structured
    terminal = o.Q if isinstance(o.Q_terminal, str) else o.Q_terminal
    p = replace(
        problem,
        ocp=replace(
            o,
            horizon=problem.evaluation.steps,
            Q=tuple(1e-4 * np.array(o.Q)),
            Q_terminal=tuple(100 * np.array(terminal)),
        ),
    )
    return PlannedOnce(
        LTVController(
            ocp_spec(p),
            tangent,
            iterations,
            1e-6,
            p.model.state_offset,
            iterations,
            True,
            None,
            st.stall_ratio,
            st.fallback_hold,
            st.qp_solver,
            st.qp_options,
            st.fallback_hold_max,
        )
    )


def jacobian_table(problem, export_dir, tangent: ca.Function, samples: int = 20) -> None:
    """The ``--jacobians`` table: the learned model's A, B (the structured export's, i.e. the
    subnets' outputs, and the net's exact Jacobian) against the true ones, at rest, and the drift
    its angle rows predict there (the chain at rest stays at rest: true 0)."""
    from snocp.model import export

    learned = {
        name: export.tangent_function(export.load_function(Path(export_dir) / export.MODE_FILES[name]))
        for name in ("structured", "autodiff")
    }
    ev, nx, nu = problem.evaluation, problem.nx, problem.nu
    rng = np.random.default_rng(0)
    states = [np.array(problem.task.goal_state, dtype=float)]
    for _ in range(samples):
        x = np.array(problem.task.goal_state, dtype=float)
        x[list(problem.task.goal_indices)] = rng.uniform(ev.goal_low, ev.goal_high)
        states.append(x)
    print(
        "\nAt rest (zero rates and torques; the goal state, then the mean over "
        f"{samples} random goals): relative error against the true Jacobians"
    )
    print(
        "| derivatives | at | A (all) | d accelerations / d angles (true 0): norm | d accelerations / d rates | B | "
        "B's weakest direction (rad/s^2 at full torque): learned / true | the angle rows' xdot (true 0): max rad/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    u_max = np.array(problem.ocp.u_upper, dtype=float)
    weakest = lambda B: np.linalg.svd(B[acc] * u_max, compute_uv=False)[-1]
    acc, ang, rate = slice(1, nx, 2), slice(0, nx, 2), slice(1, nx, 2)
    for name, f in learned.items():
        rows = []
        for x in states:
            _, At, Bt = (np.array(v) for v in tangent(x, np.zeros(nu)))
            fl, Al, Bl = (np.array(v) for v in f(x, np.zeros(nu)))
            rel = lambda a, b: np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)
            rows.append(
                (
                    rel(Al, At),
                    np.linalg.norm(Al[acc, ang]),
                    rel(Al[acc, rate], At[acc, rate]),
                    rel(Bl, Bt),
                    weakest(Bl),
                    weakest(Bt),
                    np.abs(fl.ravel()[ang]).max(),
                )
            )
        rows = np.array(rows)
        for label, r in (("goal state", rows[0]), (f"{samples} goals", rows[1:].mean(axis=0))):
            print(
                f"| {name} | {label} | {r[0]:.3f} | {r[1]:.2f} | {r[2]:.3f} | {r[3]:.3f} | {r[4]:.3f} / {r[5]:.3f} | "
                f"{r[6]:.3f} |"
            )


def quintic_ramp(x0: np.ndarray, goal: np.ndarray, steps: int, dt: float) -> np.ndarray:
    """(2N, steps + 1) states: each joint's quintic from its angle and speed in x0 (zero
    acceleration) to its goal angle at rest, and its derivative as the speed; x = (angle, speed, ...)."""
    T, tau = steps * dt, np.arange(steps + 1) / steps
    M = np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]])  # p(1), p'(1), p''(1) of c3..c5
    ref = np.empty((x0.size, steps + 1))
    for j in range(x0.size // 2):
        p0, v0 = x0[2 * j], x0[2 * j + 1] * T
        c3, c4, c5 = np.linalg.solve(M, [goal[2 * j] - p0 - v0, -v0, 0.0])
        ref[2 * j] = p0 + v0 * tau + c3 * tau**3 + c4 * tau**4 + c5 * tau**5
        ref[2 * j + 1] = (v0 + 3 * c3 * tau**2 + 4 * c4 * tau**3 + 5 * c5 * tau**4) / T
    return ref


class RampController(Controller):
    """``--ramp``: at an episode's first step, the reference becomes :func:`quintic_ramp` from the
    measured state (node k of step t's OCP tracks column t + k; the goal beyond its end)."""

    def __init__(self, problem, mpc, mode: str, steps: int):
        super().__init__(problem, mpc, mode)
        self.steps, self._started = steps, False

    def reset(self, goal=None) -> None:
        super().reset(goal)
        self._started = False

    def __call__(self, obs) -> np.ndarray:
        if not self._started:
            ramp = quintic_ramp(np.asarray(obs, dtype=float), self.goal, self.steps, self.problem.env.dt)
            self.mpc.reference = np.hstack([ramp, self.goal.reshape(-1, 1)])
            self._started = True
        return super().__call__(obs)


def _learned_AB(problem, export_dir) -> tuple[ca.Function, np.ndarray]:
    """The learned model's exported (x, u) -> (A, B) and its state offset x_o (f = A (x - x_o) + B u)."""
    from snocp.model.export import MODE_FILES, load_function

    return (
        load_function(Path(export_dir) / MODE_FILES["AB"]),
        np.array(problem.model.state_offset or np.zeros(problem.nx), dtype=float),
    )


def rest_free_tangent(problem, export_dir) -> ca.Function:
    """``--rest-free``: (x, u) -> (f, A, B) of the learned model minus its drift at rest."""
    AB, x_o = _learned_AB(problem, export_dir)
    nx, nu = problem.nx, problem.nu
    angles = np.array([1.0 if i % 2 == 0 else 0.0 for i in range(nx)])
    X, U = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    rest = X * angles
    A, B = AB(X, U)
    A_rest, _ = AB(rest, ca.DM.zeros(nu))
    f = A @ (X - x_o) + B @ U - A_rest @ (rest - x_o)
    return ca.Function("f_tangent", [X, U], [f, A - A_rest @ ca.diag(angles), B], ["x", "u"], ["f", "A", "B"])


def learned_controller(problem, art, rest_free: str | None = None):
    """The structured mode on the learned model; with ``rest_free`` its planner (and tracker) on
    :func:`rest_free_tangent`."""
    mpc = make_mpc(problem, art.export_dir, "structured", art.checkpoint)
    if rest_free is None:
        return mpc
    tangent = rest_free_tangent(problem, art.export_dir)
    if rest_free == "both":
        mpc = _oracle_sqp(problem, tangent, art.export_dir)
    if problem.ocp.plan is not None:
        mpc.planner = episode_planner(problem, lambda q: _oracle_sqp(q, tangent, art.export_dir))
    return mpc


def run(problem, mode: str, mpc, ramp: int | None = None) -> list:
    controller = Controller(problem, mpc, mode) if ramp is None else RampController(problem, mpc, mode, ramp)
    return [
        run_episode(problem, controller, i, x0, goal, seed) for i, (x0, goal, seed) in enumerate(episode_setup(problem))
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problem", default=str(ROOT / "problems" / "chain10_reach.yaml"))
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument(
        "--episodes",
        type=int,
        nargs="+",
        default=[10, 20, 20],
        help="episodes per seed (one number: the same for every seed; 0 with --jacobians: that table alone)",
    )
    ap.add_argument("--horizon", type=int, default=None, help="override ocp.horizon (both modes)")
    ap.add_argument(
        "--lqr-terminal",
        action="store_true",
        help="ocp.Q_terminal: lqr for both controllers (each from its own model), the model unchanged",
    )
    ap.add_argument(
        "--plan",
        action="store_true",
        help="ocp.plan for both controllers: plan each episode (the reachability weights of "
        "--whole-episode, each on its own model), then track the plan",
    )
    ap.add_argument("--no-jit", action="store_true")
    ap.add_argument(
        "--whole-episode",
        action="store_true",
        help="for each episode the oracle misses: is it reachable at all (one open-loop plan)",
    )
    ap.add_argument("--plan-iterations", type=int, default=40, help="SQP iterations of that plan")
    ap.add_argument("--jacobians", action="store_true", help="the learned A, B against the true ones, at rest")
    ap.add_argument(
        "--ramp",
        type=int,
        default=None,
        metavar="S",
        help="both controllers track a quintic joint-space ramp to the goal in S steps",
    )
    ap.add_argument(
        "--rest-free",
        choices=("plan", "both"),
        default=None,
        help="the learned model without its drift at rest, in the planner (plan) or everywhere (both)",
    )
    ap.add_argument(
        "--cross-plan",
        action="store_true",
        help="both models' plans: their speeds, the learned model's error along each, and the "
        "learned tracker on the exact plan (implies --plan)",
    )
    ap.add_argument(
        "--hybrid",
        nargs="+",
        default=None,
        metavar="CODE",
        help="the tracker on the exact plan with f, A, B each true (t) or learned (l), e.g. ttl (implies --plan)",
    )
    ap.add_argument(
        "--track-controls",
        action="store_true",
        help="with a plan: the trackers' control cost on u - u_plan (plan.track_controls)",
    )
    args = ap.parse_args()
    if args.track_controls and not (args.plan or args.cross_plan or args.hybrid):
        raise SystemExit("--track-controls: the trackers follow a plan only with --plan, --cross-plan or --hybrid")
    if args.hybrid and any(len(c) != 3 or set(c) - set("tl") for c in args.hybrid):
        raise SystemExit(f"--hybrid: expected codes of three letters t or l (f, A, B), got {' '.join(args.hybrid)}")
    problem = load_problem(args.problem)
    if problem.env.id != "snocp/ChainArm-v0":
        raise SystemExit(
            f"{args.problem}: env.id: expected snocp/ChainArm-v0 (the chain's equations), got {problem.env.id}"
        )
    episodes = args.episodes * len(args.seeds) if len(args.episodes) == 1 else args.episodes
    if len(episodes) != len(args.seeds):
        raise SystemExit(f"--episodes: expected one number or one per seed ({len(args.seeds)}), got {len(episodes)}")
    art = build(problem, args.results_dir)  # the file's model (its rounds are keyed by its controller)
    if args.horizon:  # the controllers' horizon only
        problem = replace(problem, ocp=replace(problem.ocp, horizon=args.horizon))
    if args.plan or args.cross_plan or args.hybrid:  # the controllers' plan only
        problem = replace(problem, ocp=reach_plan(problem.ocp))
        if args.track_controls:
            problem = replace(problem, ocp=replace(problem.ocp, plan=replace(problem.ocp.plan, track_controls=True)))
    if args.ramp is not None and (problem.ocp.plan is not None or args.ramp < 1):
        raise SystemExit("--ramp: expected a number of steps >= 1, without a plan (--plan, --cross-plan, ocp.plan)")
    if args.rest_free == "plan" and problem.ocp.plan is None:
        raise SystemExit("--rest-free plan: the controllers plan only with --plan (or ocp.plan in the file)")
    if args.lqr_terminal:  # the controllers' terminal weight only
        problem = replace(problem, ocp=replace(problem.ocp, Q_terminal=LQR_TERMINAL))
    jit = not args.no_jit and shutil.which("gcc") is not None
    tangent = exact_tangent(problem, jit)
    print(
        f"{args.problem}: oracle (true equations, {'JIT' if jit else 'interpreted'}) and structured "
        f"(model {art.model_info.get('hash')}), horizon {problem.ocp.horizon}, terminal weight "
        f"{'lqr' if args.lqr_terminal else 'Q_terminal'}, {'plan then track' if problem.ocp.plan else 'no plan'}"
        f"{f', ramp {args.ramp} steps' if args.ramp else ''}"
        f"{f', learned model without its drift at rest ({args.rest_free})' if args.rest_free else ''}",
        flush=True,
    )
    if args.jacobians:
        jacobian_table(problem, art.export_dir, tangent)
        print()
    if not any(episodes):  # --episodes 0: the table alone
        return
    if args.cross_plan:
        cross_plan(problem, art, tangent, args.seeds, episodes)
        return
    if args.hybrid:
        hybrid_tracking(problem, art, tangent, args.seeds, episodes, args.hybrid)
        return
    print(
        "| seed | episodes | oracle success | structured success | oracle final error median | "
        "structured final error median | both fail | oracle s | structured s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    totals, missed = np.zeros(3, dtype=int), []
    for seed, n in zip(args.seeds, episodes):
        p = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=n))
        t0 = time.monotonic()
        oracle = run(p, "oracle", oracle_controller(p, tangent, art.export_dir), args.ramp)
        t1 = time.monotonic()
        learned = run(p, "structured", learned_controller(p, art, args.rest_free), args.ramp)
        t2 = time.monotonic()
        so, sl = sum(e.success for e in oracle), sum(e.success for e in learned)
        both = sum(not a.success and not b.success for a, b in zip(oracle, learned))
        totals += (n, so, sl)
        print(
            f"| {seed} | {n} | {so}/{n} | {sl}/{n} | {np.median([e.final_error for e in oracle]):.4f} | "
            f"{np.median([e.final_error for e in learned]):.4f} | {both} | {t1 - t0:.0f} | {t2 - t1:.0f} |",
            flush=True,
        )
        if args.whole_episode:
            missed.append((p, [e.index for e in oracle if not e.success]))
    n, so, sl = totals
    print(
        f"all: oracle {so}/{n} = {so / n:.2f}, structured {sl}/{n} = {sl / n:.2f} "
        f"(structured / oracle {sl / max(so, 1):.2f})"
    )
    if missed:
        reachability(missed, tangent, args.plan_iterations)


def _speeds_and_error(plan, tangent: ca.Function, learned: ca.Function, scale: np.ndarray) -> tuple:
    """A plan's mean and max joint speed, and the learned model's RMS xdot error along it (each
    entry over ``scale``)."""
    X, U = plan.X, plan.U
    err = [
        (np.array(learned(X[:, k], U[:, k])).ravel() - np.array(tangent(X[:, k], U[:, k])[0]).ravel()) / scale
        for k in range(U.shape[1])
    ]
    rates = np.abs(X[1::2])
    return rates.mean(), rates.max(), float(np.sqrt(np.mean(np.square(err))))


def cross_plan(problem, art, tangent: ca.Function, seeds: list[int], episodes: list[int]) -> None:
    """The ``--cross-plan`` table (module docstring)."""
    from snocp.model.export import MODE_FILES, load_function

    learned = load_function(Path(art.export_dir) / MODE_FILES["structured"])
    data = np.load(art.data_path)
    scale = data["xdot"].std(axis=0)
    pick = np.random.default_rng(0).choice(len(data["x"]), 300, replace=False)
    random_err = float(
        np.sqrt(
            np.mean(
                np.square(
                    [
                        (
                            np.array(learned(data["x"][i], data["u"][i])).ravel()
                            - np.array(tangent(data["x"][i], data["u"][i])[0]).ravel()
                        )
                        / scale
                        for i in pick
                    ]
                )
            )
        )
    )
    print(
        f"the learned model's RMS error (xdot over its training std) on 300 random training samples: {random_err:.3f}"
    )
    print(
        "| seed | episode | exact plan: mean / max joint speed | its error | learned plan: mean / max joint speed | "
        "its error | learned tracker on the exact plan: success | final error | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    reached = total = 0
    for seed, n in zip(seeds, episodes):
        p = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=n))
        exact = oracle_controller(p, tangent, art.export_dir)
        tracker = make_mpc(p, art.export_dir, "structured", art.checkpoint)
        learned_planner = tracker.planner
        for i, (x0, goal, reset_seed) in enumerate(episode_setup(p)):
            t0 = time.monotonic()
            tracker.planner = exact.planner
            e = run_episode(p, Controller(p, tracker, "structured"), i, x0, goal, reset_seed)
            P_exact = tracker.episode_plan
            P_learned, _, _ = learned_planner.solve(e.X[0], e.goal, 0, None)
            me, xe, ee = _speeds_and_error(P_exact, tangent, learned, scale)
            row = f"| {seed} | {i} | {me:.2f} / {xe:.2f} | {ee:.3f} | "
            if P_learned is not None:
                ml, xl, el = _speeds_and_error(P_learned, tangent, learned, scale)
                row += f"{ml:.2f} / {xl:.2f} | {el:.3f} | "
            else:
                row += "failed | - | "
            reached, total = reached + e.success, total + 1
            print(
                row + f"{'yes' if e.success else 'no'} | {e.final_error:.3f} | {time.monotonic() - t0:.0f} |",
                flush=True,
            )
    print(f"the learned tracker on the exact plan: {reached}/{total}")


def hybrid_tangent(problem, export_dir, tangent: ca.Function, code: str) -> ca.Function:
    """``--hybrid``: (x, u) -> (f, A, B), each of the three from the true equations (``t``) or the
    learned model's A, B (``l``: f = A (x - x_o) + B u, as the structured mode predicts)."""
    AB, x_o = _learned_AB(problem, export_dir)
    X, U = ca.MX.sym("x", problem.nx), ca.MX.sym("u", problem.nu)
    A, B = AB(X, U)
    parts = {"t": tangent(X, U), "l": (A @ (X - x_o) + B @ U, A, B)}
    return ca.Function("f_tangent", [X, U], [parts[c][i] for i, c in enumerate(code)], ["x", "u"], ["f", "A", "B"])


def hybrid_tracking(
    problem, art, tangent: ca.Function, seeds: list[int], episodes: list[int], codes: list[str]
) -> None:
    """The ``--hybrid`` table (module docstring): one row per code, the exact plan tracked."""
    print("| f, A, B from (t true, l learned) | seed | episodes | success | final error median | failed episodes | s |")
    print("|---|---|---|---|---|---|---|")
    for seed, n in zip(seeds, episodes):
        p = replace(problem, evaluation=replace(problem.evaluation, seed=seed, episodes=n))
        exact = oracle_controller(p, tangent, art.export_dir)
        for code in codes:
            tracker = _oracle_sqp(p, hybrid_tangent(p, art.export_dir, tangent, code), art.export_dir)
            tracker.planner = exact.planner
            t0 = time.monotonic()
            out = [
                run_episode(p, Controller(p, tracker, "structured"), i, x0, goal, reset_seed)
                for i, (x0, goal, reset_seed) in enumerate(episode_setup(p))
            ]
            print(
                f"| {code} | {seed} | {n} | {sum(e.success for e in out)}/{n} | "
                f"{np.median([e.final_error for e in out]):.3f} | {[e.index for e in out if not e.success]} | "
                f"{time.monotonic() - t0:.0f} |",
                flush=True,
            )


def reachability(missed: list, tangent: ca.Function, iterations: int) -> None:
    """The ``--whole-episode`` table: the episodes the oracle MPC missed, planned whole, open loop."""
    print(
        f"\nEpisodes the oracle MPC missed, planned once over the whole episode ({iterations} SQP "
        "iterations) and applied open loop:"
    )
    print(
        "| seed | episode | reached (open loop) | max angle error | max rate error | "
        "steps at a torque limit (most-saturated joint) | plan s |"
    )
    print("|---|---|---|---|---|---|---|")
    reached = total = 0
    for p, indices in missed:
        setups = episode_setup(p)
        for i in indices:
            x0, goal, seed = setups[i]
            t0 = time.monotonic()
            e = run_episode(p, Controller(p, whole_episode_planner(p, tangent, iterations), "plan"), i, x0, goal, seed)
            err = np.abs(e.X[-1] - e.goal)
            at_limit = np.mean(np.abs(e.U) >= 0.99 * np.array(p.ocp.u_upper), axis=0).max()
            reached, total = reached + e.success, total + 1
            print(
                f"| {p.evaluation.seed} | {i} | {'yes' if e.success else 'no'} | {err[0::2].max():.4f} | "
                f"{err[1::2].max():.4f} | {at_limit:.0%} | {time.monotonic() - t0:.0f} |",
                flush=True,
            )
    print(f"reachable in the episode's time: {reached} of the {total} episodes the oracle MPC missed")


if __name__ == "__main__":
    main()
