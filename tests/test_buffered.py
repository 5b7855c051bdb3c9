"""The per-step path without DM conversions (snocp.control.buffered) and the batched horizon pass
(export.ab_horizon_function) give the values of the plain CasADi calls they replace."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from snocp.control.buffered import BufferedFunction
from snocp.control.factory import make_mpc
from snocp.model import export
from snocp.runs.controller import Controller
from snocp.runs.episode import run_episode


def test_buffered_function_returns_what_the_plain_call_returns():
    """Dense and sparse inputs and outputs, scalars, column vectors; each call's outputs are its own
    arrays (a later call does not overwrite them)."""
    x, M = ca.MX.sym("x", 3), ca.MX.sym("M", ca.Sparsity.lower(3))
    Y = ca.MX.sym("Y", 2, 4)
    y = ca.mtimes(M, x)
    f = ca.Function(
        "f", [x, M, Y], [y, ca.jacobian(y, x), ca.sumsqr(x) + ca.sum1(ca.sum2(Y)), 2 * Y, ca.MX(ca.Sparsity(2, 1))]
    )
    fb = BufferedFunction(f)
    rng = np.random.default_rng(0)
    first = None
    for _ in range(3):
        args = (rng.normal(size=3), np.tril(rng.normal(size=(3, 3))), rng.normal(size=(2, 4)))
        out, ref = fb(*args), f(*args)
        assert [o.shape for o in out] == [(3,), (3, 3), (), (2, 4), (2,)]
        for o, r in zip(out, ref):
            assert np.array_equal(o, np.array(r).reshape(o.shape))
        if first is None:
            first, kept = out, [o.copy() for o in out]
    assert all(np.array_equal(a, b) for a, b in zip(first, kept))  # not overwritten by later calls
    with pytest.raises(TypeError, match="expected 3 arguments"):
        fb(np.zeros(3))
    # the same number of entries in the wrong shape is refused, not read in the wrong order
    with pytest.raises(ValueError, match=r"input 2 \(i2\): expected shape \(2, 4\), got \(4, 2\)"):
        fb(np.zeros(3), np.eye(3), np.zeros((4, 2)))
    col = fb(np.arange(3.0).reshape(3, 1), np.eye(3), np.ones((2, 4)))  # a column for a vector is fine
    assert np.array_equal(col[0], np.arange(3.0))


def test_a_caught_interrupt_does_not_stop_the_next_solve():
    """A Ctrl-C held during a solver call raises once when the call returns; a caller that catches
    it (a notebook, a user's loop) can solve again."""
    import os
    import signal

    from snocp.util import interrupts

    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts.solving():
                os.kill(os.getpid(), signal.SIGINT)  # lands inside the "solve": held
        with interrupts.solving():  # the next solve runs to its end
            pass
        with pytest.raises(KeyboardInterrupt):  # outside a solve: at once, as Python's own
            os.kill(os.getpid(), signal.SIGINT)
        with interrupts.solving():
            pass
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        interrupts._state["installed"] = False


@pytest.mark.parametrize("control_affine,activation", [(False, "tanh"), (True, "tanh"), (False, "relu")])
def test_horizon_pass_equals_the_mapped_network(control_affine, activation):
    """One batched pass of each subnet gives A, B of every node in the layout of AB.map(N), and
    autodiff through it the exact tangent (f, df/dx, df/du) of the mapped autodiff function."""
    rng = np.random.default_rng(1)
    nx, nu, N = 3, 2, 7
    n_in = nx if control_affine else nx + nu

    def layers(n_out):
        sizes = [n_in, 16, 8, n_out]
        return tuple((rng.normal(size=(o, i)), rng.normal(size=o)) for i, o in zip(sizes[:-1], sizes[1:]))

    net = export.NetWeights(nx, nu, layers(nx * nx), layers(nx * nu), activation, (0.3, -0.2, 0.1), control_affine)
    X, U = rng.normal(size=(nx, N)), rng.normal(size=(nu, N))
    pairs = [
        (export.ab_function(net).map(N), export.ab_horizon_function(net, N)),
        (
            export.tangent_function(export.dynamics_function(net, "autodiff")).map(N),
            export.tangent_horizon_function(net, N),
        ),
    ]
    for mapped, batched in pairs:
        out_m, out_b = mapped(X, U), batched(X, U)
        assert len(out_m) == len(out_b)
        for m, b in zip(out_m, out_b):
            assert m.shape == b.shape
            assert np.allclose(np.array(m), np.array(b), rtol=1e-10, atol=1e-10)


def test_structured_controller_with_the_horizon_pass_runs_the_same_closed_loop(small_arm, tmp_path):
    """make_mpc with the network's weights (the export's weights.npz: batched horizon pass) and
    without them (an export of only the CasADi functions: mapped AB) apply the same controls."""
    import shutil

    problem, art, _ = small_arm
    bare = tmp_path / "export"
    shutil.copytree(art.export_dir, bare)
    (bare / export.WEIGHTS_FILE).unlink()
    x0, goal = np.array([0.6, 0.0, -0.6, 0.0]), np.array([-0.2, 0.4])
    runs = {}
    for name, where in (("mapped", bare), ("batched", art.export_dir)):
        ctrl = Controller(problem, make_mpc(problem, where, "structured"), "structured")
        assert (ctrl.mpc.linearizer.AB_map.fn.name() == "AB_horizon") == (name == "batched")
        runs[name] = run_episode(problem, ctrl, 0, x0, goal, seed=0)
    U = {k: np.array([r.u for r in v.records]) for k, v in runs.items()}
    assert U["mapped"].shape == U["batched"].shape and len(U["mapped"]) == problem.evaluation.steps
    assert np.allclose(U["mapped"], U["batched"], atol=1e-8)
