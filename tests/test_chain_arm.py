"""The N-link chain (scaling studies): gymnasium API, and N = 2 is the two-link arm."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from snocp.plants.envs.chain_arm import ChainArmEnv
from snocp.plants.envs.two_link_arm import TwoLinkArmEnv


def test_registered_and_passes_check_env():
    env = gym.make("snocp/ChainArm-v0", n_links=4, dt=0.05)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (8,) and env.action_space.shape == (4,)
    env.close()


def test_two_links_behave_like_the_two_link_arm():
    chain, arm = ChainArmEnv(n_links=2), TwoLinkArmEnv()
    x = np.array([0.3, 0.5, -0.4, 0.2])
    chain.reset(options={"state": x})
    arm.reset(options={"state": x})
    for _ in range(10):
        chain.step(np.array([0.5, -0.3]))
        arm.step(np.array([0.5, -0.3]))
    assert np.max(np.abs(chain.state - arm.state)) < 1e-3
    assert np.max(np.abs(chain.state - x)) > 0.1  # and it moved
    chain.close()
    arm.close()


def test_joint_friction_gives_the_terminal_speed_and_torques_are_per_joint():
    """One link, constant torque tau against friction b: the speed settles at tau / b (3 rad/s
    here, time constant I / b = 0.83 s); per-joint limits shape the action box."""
    env = ChainArmEnv(n_links=1, max_torque=0.3, joint_damping=0.1, substeps=20, max_angle=100.0)
    env.reset(options={"state": np.zeros(2)})
    for _ in range(100):  # 5 s
        _, _, terminated, _, _ = env.step(np.array([0.3]))
        assert not terminated
    assert abs(env.state[1] - 3.0) < 0.03, env.state
    env.close()
    env = ChainArmEnv(n_links=3, max_torque=[4.0, 2.0, 1.0], joint_damping=[1.0, 0.5, 0.25])
    assert np.allclose(env.action_space.high, [4.0, 2.0, 1.0]) and np.allclose(env.action_space.low, [-4.0, -2.0, -1.0])
    env.close()


def test_the_casadi_equations_reproduce_pybullet_steps():
    """chain_arm.casadi_step (the exact-model reference of benchmarks/chain_oracle.py) chained over
    the env's substeps gives PyBullet's step, with damping and per-joint torques."""
    from snocp.plants.envs.chain_arm import casadi_step

    n, dt, substeps, damping = 4, 0.05, 20, [2.0, 1.0, 0.5, 0.25]
    env = gym.make(
        "snocp/ChainArm-v0", n_links=n, dt=dt, substeps=substeps, max_torque=[6.0, 3.0, 1.5, 1.5], joint_damping=damping
    )
    sub = casadi_step(n, dt, substeps, damping)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.uniform(-0.8, 0.8, 2 * n)
        u = (rng.uniform(-1, 1, n) * [6.0, 3.0, 1.5, 1.5]).astype(np.float32).astype(np.float64)
        env.reset(options={"state": x})
        env.step(u.astype(np.float32))
        xk = x
        for _ in range(substeps):
            xk = np.array(sub(xk, u)[0]).ravel()
        assert np.abs(xk - x).max() > 0.05  # it moved
        np.testing.assert_allclose(xk, env.unwrapped.state, atol=1e-6)
    env.close()


def _chain_oracle():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "chain_oracle.py"
    sp = importlib.util.spec_from_file_location("chain_oracle", path)
    mod = importlib.util.module_from_spec(sp)
    sp.loader.exec_module(mod)
    return mod


def test_the_oracle_benchmarks_tangent_is_the_chained_maps_jacobian(tmp_path):
    """benchmarks/chain_oracle.py's (f, A, B): f the env step as an Euler difference quotient, and
    A, B its Jacobians by the chained substeps, equal to CasADi's Jacobian of the whole map."""
    from pathlib import Path

    import casadi as ca
    import yaml

    from snocp.plants.envs.chain_arm import casadi_step
    from snocp.problem import load_problem
    from tests.conftest import write_problem

    mod = _chain_oracle()
    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "problems" / "chain6_reach.yaml").read_text())
    cfg["env"]["kwargs"]["substeps"] = 5
    problem = load_problem(write_problem(tmp_path / "c6.yaml", cfg))
    tangent = mod.exact_tangent(problem, jit=False)
    kw = problem.env.kwargs
    sub = casadi_step(6, problem.env.dt, 5, kw["joint_damping"])
    x, u = ca.MX.sym("x", 12), ca.MX.sym("u", 6)
    xk = x
    for _ in range(5):
        xk = sub(xk, u)[0]
    f = (xk - x) / problem.env.dt
    whole = ca.Function("w", [x, u], [f, ca.jacobian(f, x), ca.jacobian(f, u)])
    rng = np.random.default_rng(0)
    x0, u0 = rng.uniform(-0.5, 0.5, 12), rng.uniform(-3, 3, 6)
    for mine, ref in zip(tangent(x0, u0), whole(x0, u0)):
        np.testing.assert_allclose(np.array(mine), np.array(ref), atol=1e-9)
    assert np.abs(np.array(tangent(x0, u0)[1])).max() > 1.0  # a real Jacobian, not zeros


def test_the_whole_episode_plan_reaches_a_goal_open_loop(tmp_path):
    """chain_oracle.py --whole-episode: one plan on the exact equations, replayed open loop in
    PyBullet, ends at the goal (the reachability test must see a reachable goal as reachable)."""
    from dataclasses import replace
    from pathlib import Path

    import yaml

    from snocp.problem import load_problem
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup, run_episode
    from tests.conftest import write_problem

    mod = _chain_oracle()
    cfg = yaml.safe_load((Path(__file__).resolve().parents[1] / "problems" / "chain6_reach.yaml").read_text())
    cfg["evaluation"].update(steps=40, episodes=1)
    problem = load_problem(write_problem(tmp_path / "c6.yaml", cfg))
    problem = replace(
        problem,
        evaluation=replace(problem.evaluation, success=replace(problem.evaluation.success, tolerance=(0.05, 0.1) * 6)),
    )
    planner = mod.whole_episode_planner(problem, mod.exact_tangent(problem, jit=False), 30)
    x0, goal, seed = episode_setup(problem)[0]
    episode = run_episode(problem, Controller(problem, planner, "plan"), 0, x0, goal, seed)
    assert len(planner.records) == 1  # planned once, then replayed
    assert np.abs(episode.X[0, 0::2] - episode.goal[0::2]).max() > 0.2  # a real move
    assert episode.success, np.abs(episode.X[-1] - episode.goal).max()


def test_the_ramp_starts_at_the_state_ends_at_rest_on_the_goal_and_its_speeds_are_its_slope():
    """chain_oracle.py --ramp: each joint's quintic from the measured angle and speed to the goal
    at rest; the speed rows are the angle rows' derivative (so the reference is consistent)."""
    mod = _chain_oracle()
    x0 = np.array([0.3, 0.5, -0.2, 0.0, 0.1, -0.8])
    goal = np.array([-0.1, 0.0, 0.4, 0.0, 0.1, 0.0])
    dt, steps = 0.05, 70
    ref = mod.quintic_ramp(x0, goal, steps, dt)
    assert ref.shape == (6, steps + 1)
    np.testing.assert_allclose(ref[:, 0], x0, atol=1e-12)
    np.testing.assert_allclose(ref[:, -1], goal, atol=1e-12)
    slope = np.gradient(ref[0::2], dt, axis=1)
    np.testing.assert_allclose(slope[:, 2:-2], ref[1::2, 2:-2], atol=2e-3)
    assert np.abs(ref[0] - np.linspace(0.3, -0.1, steps + 1)).max() > 0.01  # a quintic, not a line


def test_the_rest_free_model_has_no_drift_at_rest_and_keeps_the_learned_B(small_arm):
    """chain_oracle.py --rest-free: f(x, u) - f(x_r, 0) is zero at rest with no torque at any angle
    (where the learned model drifts), equals f minus that drift elsewhere, and keeps B."""
    from snocp.model import export

    mod = _chain_oracle()
    problem, art, _ = small_arm
    tangent = mod.rest_free_tangent(problem, art.export_dir)
    f = export.load_function(art.export_dir / export.MODE_FILES["structured"])
    AB = export.load_function(art.export_dir / export.MODE_FILES["AB"])
    rng = np.random.default_rng(0)
    drift = 0.0
    for _ in range(5):
        rest = np.zeros(problem.nx)
        rest[0::2] = rng.uniform(-1, 1, problem.nx // 2)
        drift = max(drift, float(np.abs(np.array(f(rest, np.zeros(problem.nu)))).max()))
        np.testing.assert_allclose(np.array(tangent(rest, np.zeros(problem.nu))[0]), 0.0, atol=1e-12)
        x, u = rng.uniform(-1, 1, problem.nx), rng.uniform(-1, 1, problem.nu)
        x_r = x * np.tile([1.0, 0.0], problem.nx // 2)
        fr, A, B = (np.array(v) for v in tangent(x, u))
        np.testing.assert_allclose(
            fr.ravel(), (np.array(f(x, u)) - np.array(f(x_r, np.zeros(problem.nu)))).ravel(), atol=1e-10
        )
        np.testing.assert_allclose(B, np.array(AB(x, u)[1]), atol=1e-12)
    assert drift > 1e-3  # the learned model does drift at rest: the test sees the removal


def test_the_hybrid_tangent_takes_each_part_from_its_source(small_arm):
    """chain_oracle.py --hybrid: f, A and B each from the true function (t) or the learned model (l:
    f = A x + B u with the structured export's A, B), as the three letters say."""
    import casadi as ca

    from snocp.model import export

    mod = _chain_oracle()
    problem, art, _ = small_arm
    nx, nu = problem.nx, problem.nu
    X, U = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    true = ca.Function("t", [X, U], [ca.sin(X) + ca.sum1(U), 3 * ca.MX.eye(nx) + ca.cos(X[0]), ca.MX.ones(nx, nu)])
    AB = export.load_function(art.export_dir / export.MODE_FILES["AB"])
    f_learned = export.load_function(art.export_dir / export.MODE_FILES["structured"])
    rng = np.random.default_rng(1)
    x, u = rng.uniform(-1, 1, nx), rng.uniform(-1, 1, nu)
    learned = (np.array(f_learned(x, u)), *(np.array(v) for v in AB(x, u)))
    exact = [np.array(v) for v in true(x, u)]
    for code in ("ttt", "lll", "ttl", "tlt", "ltt"):
        got = [np.array(v) for v in mod.hybrid_tangent(problem, art.export_dir, true, code)(x, u)]
        for part, letter, g in zip(range(3), code, got):
            np.testing.assert_allclose(g.ravel(), (exact if letter == "t" else learned)[part].ravel(), atol=1e-10)
    assert np.abs(learned[2] - exact[2]).max() > 1e-3  # the sources differ, so a wrong pick would show
