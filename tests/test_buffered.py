"""The per-step path without DM conversions (snocp.control.buffered), the batched horizon pass
(export.ab_horizon_function, and in numpy snocp.control.netpass) and the two-node passes that
remember their nodes (snocp.control.linearization.NodeCache) give the values of the plain CasADi
calls they replace."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from snocp.control.buffered import BufferedFunction
from snocp.control.factory import make_mpc
from snocp.control.linearization import NodeCache
from snocp.control.netpass import NetPass, one_blas_thread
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


def _random_net(rng, control_affine: bool, activation: str, wrap: tuple = (), nx: int = 3, nu: int = 2):
    n_in = nx if control_affine else nx + nu

    def layers(n_out):
        sizes = [n_in, 16, 8, n_out]
        return tuple((rng.normal(size=(o, i)), rng.normal(size=o)) for i, o in zip(sizes[:-1], sizes[1:]))

    offset = tuple(rng.normal(size=nx) * 0.3)
    return export.NetWeights(nx, nu, layers(nx * nx), layers(nx * nu), activation, offset, control_affine, wrap)


@pytest.mark.parametrize("control_affine,activation", [(False, "tanh"), (True, "tanh"), (False, "relu")])
def test_horizon_pass_equals_the_mapped_network(control_affine, activation):
    """One batched pass of each subnet gives A, B of every node in the layout of AB.map(N), and
    autodiff through it the exact tangent (f, df/dx, df/du) of the mapped autodiff function."""
    rng = np.random.default_rng(1)
    nx, nu, N = 3, 2, 7
    net = _random_net(rng, control_affine, activation)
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


@pytest.mark.parametrize("activation", ["tanh", "relu", "softplus", "sigmoid"])
@pytest.mark.parametrize("control_affine", [False, True])
def test_numpy_pass_equals_the_casadi_passes(control_affine, activation):
    """NetPass.ab and .tangent give the values and layouts of ab_horizon_function and
    tangent_horizon_function (to rounding), on any number of nodes, wrapped angles included."""
    rng = np.random.default_rng(2)
    net = _random_net(rng, control_affine, activation, wrap=(0, 2), nx=4)
    P = NetPass(net)
    for N in (1, 2, 7):
        X, U = rng.normal(size=(4, N)) * 2, rng.normal(size=(2, N))
        for mine, theirs in (
            (P.ab, export.ab_horizon_function(net, N)),
            (P.tangent, export.tangent_horizon_function(net, N)),
        ):
            out_c = [np.array(v) for v in theirs(X, U)]
            out_n = mine(X, U)
            assert [o.shape for o in out_n] == [o.shape for o in out_c]
            for n, c in zip(out_n, out_c):
                assert np.allclose(n, c, rtol=1e-11, atol=1e-11)


def test_numpy_pass_of_folded_members_uses_their_blocks():
    """The fold of train.members fits (snocp.model.net.average_state_dicts) has block-diagonal
    hidden-to-hidden layers: NetPass multiplies by each member's block alone, to the CasADi
    passes' values; a trained dense layer stays one product."""
    import torch

    from snocp.model.net import StructuredDynamics, average_state_dicts

    torch.manual_seed(0)
    nx, nu, K = 4, 2, 3
    nets = [StructuredDynamics(nx, nu, hidden=(16, 16), control_affine=True) for _ in range(K)]
    model = {"activation": "tanh", "control_affine": True}
    folded = {"state_dict": average_state_dicts([n.state_dict() for n in nets]), "model": model, "nx": nx, "nu": nu}
    single = {"state_dict": nets[0].state_dict(), "model": model, "nx": nx, "nu": nu}
    for ckpt, blocks in ((folded, K), (single, None)):
        net = export.weights_from_checkpoint(ckpt)
        P = NetPass(net)
        for layers in (P.A_layers, P.B_layers):
            assert [None if layer.blocks is None else len(layer.blocks) for layer in layers] == [None, blocks, None]
        rng = np.random.default_rng(4)
        for N in (1, 5):
            X, U = rng.normal(size=(nx, N)), rng.normal(size=(nu, N))
            for mine, theirs in (
                (P.ab, export.ab_horizon_function(net, N)),
                (P.tangent, export.tangent_horizon_function(net, N)),
            ):
                for n, c in zip(mine(X, U), theirs(X, U)):
                    assert np.allclose(n, np.array(c), rtol=1e-11, atol=1e-11)


def test_one_blas_thread_restores_the_thread_count():
    """Inside the block numpy's OpenBLAS (where found) runs one thread; after it, what it ran before."""
    from snocp.control import netpass

    with one_blas_thread():
        pass
    set_local = netpass._SET_THREADS[0]
    if set_local is None:
        pytest.skip("numpy's BLAS is not an OpenBLAS with openblas_set_num_threads_local")
    before = set_local(3)
    try:
        with one_blas_thread():
            assert set_local(1) == 1
        assert set_local(3) == 3
    finally:
        set_local(before)


@pytest.mark.parametrize("numpy_batch", [False, True])
def test_node_cache_gives_the_mapped_values_and_evaluates_each_node_once(numpy_batch):
    """The two-node pass equals fn.map(2) (the same bits on CasADi), evaluates only nodes it has not
    seen, and keys A(x), B(x) of a control-affine net on x alone; the exact tangent's f needs u."""
    rng = np.random.default_rng(3)
    net = _random_net(rng, True, "tanh")
    P = NetPass(net)
    fns = {
        "ab": (export.ab_function(net), P.ab),
        "tangent": (export.tangent_function(export.dynamics_function(net, "autodiff")), P.tangent),
    }
    for name, (fn, batch) in fns.items():
        calls = []

        def counted(X, U, batch=batch, calls=calls):
            calls.append(X.shape[1])
            return batch(X, U)

        cache = NodeCache(fn, counted if numpy_batch else None)
        assert cache.uses_u == (name == "tangent")
        mapped = fn.map(2)
        X, U = rng.normal(size=(3, 2)), rng.normal(size=(2, 2))
        for X2, U2 in ((X, U), (X, U), (X[:, ::-1], U[:, ::-1]), (X[:, [0, 0]], U[:, [0, 0]])):
            for got, want in zip(cache(X2, U2), mapped(X2, U2)):
                if numpy_batch:
                    assert np.allclose(got, np.array(want), rtol=1e-11, atol=1e-11)
                else:
                    assert np.array_equal(got, np.array(want))
        new_u = cache(X, U + 1.0)  # the same states, other controls
        if numpy_batch:
            assert calls == [1, 1] + ([1, 1] if name == "tangent" else [])
        for got, want in zip(new_u, mapped(X, U + 1.0)):
            assert np.allclose(got, np.array(want), rtol=1e-11, atol=1e-11)
        cache.clear()
        assert not cache.nodes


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
        assert (ctrl.mpc.linearizer.source.batch is not None) == (name == "batched")
        runs[name] = run_episode(problem, ctrl, 0, x0, goal, seed=0)
    U = {k: np.array([r.u for r in v.records]) for k, v in runs.items()}
    assert U["mapped"].shape == U["batched"].shape and len(U["mapped"]) == problem.evaluation.steps
    assert np.allclose(U["mapped"], U["batched"], atol=1e-8)
