"""The network's batched passes in numpy, for the MPC's per-step path (:class:`NetPass`).

``export.ab_horizon_function`` and ``export.tangent_horizon_function`` give A, B and the exact
tangent (f, df/dx, df/du) of a structured network at every node of a horizon as CasADi
Functions. :class:`NetPass` computes the same values, to rounding, on numpy's BLAS and on any
number of nodes: CasADi's own OpenBLAS is built for a generic x86-64 (no AVX), so on the 10-link
chain's 384-wide net its products ran about three times slower than numpy's (docs/performance.md).
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from snocp.model.export import NetWeights, offset_error


def _tanh(z: np.ndarray) -> np.ndarray:
    """tanh(z) in place, as 1 - 2 / (exp(2 z) + 1): the same values to about 1e-16 (absolute) in
    half of ``np.tanh``'s time, whose float64 loop is not vectorised (0.15 ms against 0.07 ms on a
    384 x 30 layer); exp's overflow at large z gives 1 - 0 = 1 exactly."""
    np.multiply(z, 2.0, out=z)
    with np.errstate(over="ignore"):
        np.exp(z, out=z)
    z += 1.0
    np.divide(2.0, z, out=z)
    return np.subtract(1.0, z, out=z)


# name -> (the activation, in place where numpy can; its derivative from the pre-activation z and the value h)
_ACTIVATIONS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray, np.ndarray], np.ndarray]]] = {
    "tanh": (_tanh, lambda z, h: 1.0 - h * h),
    "relu": (lambda z: np.maximum(z, 0.0, out=z), lambda z, h: (z > 0).astype(float)),
    "softplus": (lambda z: np.log1p(np.exp(z)), lambda z, h: 1.0 / (1.0 + np.exp(-z))),
    "sigmoid": (lambda z: 1.0 / (1.0 + np.exp(-z)), lambda z, h: h * (1.0 - h)),
}


_SET_THREADS: list = []  # [openblas_set_num_threads_local or None], looked up on the first pass


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's BLAS at one thread in this block, where it is OpenBLAS (its thread-local
    ``openblas_set_num_threads_local``); elsewhere nothing is changed. numpy keeps its own BLAS
    thread count in the main process (snocp/__init__.py), and a second thread on cores that the
    episodes already fill made the 10-link chain's horizon pass six times slower."""
    if not _SET_THREADS:
        _SET_THREADS.append(_openblas_threads_local())
    set_local = _SET_THREADS[0]
    before = set_local(1) if set_local is not None else None
    try:
        yield
    finally:
        if set_local is not None and before is not None:
            set_local(before)


def _openblas_threads_local() -> Callable[[int], int] | None:
    """``openblas_set_num_threads_local`` of the OpenBLAS that numpy loaded, or None."""
    here = Path(np.__file__).parent
    found = [
        *glob.glob(str(here.parent / "numpy.libs" / "*openblas*")),
        *glob.glob(str(here / ".dylibs" / "*openblas*")),
    ]
    for lib in found:
        try:
            fn = ctypes.CDLL(lib).openblas_set_num_threads_local
        except (OSError, AttributeError):
            continue
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
        return fn
    return None


class Layer:
    """One affine layer W h + b, with W's diagonal blocks where it is block diagonal.

    ``train.members`` folds K fits into one net K times as wide whose hidden-to-hidden layers are
    block diagonal (snocp.model.members): K products of one block each do a K-th of the dense
    product's work, to the same values (the off-diagonal blocks are exact zeros). On the 10-link
    chain's 384-wide net of 3 members: 0.10 ms against 0.27 ms a layer on 30 nodes."""

    def __init__(self, W: np.ndarray, b: np.ndarray):
        self.W = np.ascontiguousarray(W)
        self.b = b.reshape(-1, 1)
        self.blocks = _diagonal_blocks(self.W)

    def forward(self, h: np.ndarray) -> np.ndarray:
        """W h + b for the columns of h."""
        if self.blocks is None:
            a = self.W @ h
        else:
            a = np.empty((self.W.shape[0], h.shape[1]))
            for rows, cols, block in self.blocks:
                np.matmul(block, h[cols], out=a[rows])
        a += self.b
        return a

    def backward(self, G: np.ndarray) -> np.ndarray:
        """G W, for the rows of G (a vector-Jacobian product through the layer)."""
        if self.blocks is None:
            return G @ self.W
        out = np.empty((G.shape[0], self.W.shape[1]))
        for rows, cols, block in self.blocks:
            np.matmul(G[:, rows], block, out=out[:, cols])
        return out


def _diagonal_blocks(W: np.ndarray) -> list[tuple[slice, slice, np.ndarray]] | None:
    """(rows, columns, block) of W's finest partition into K x K equal blocks, K > 1, whose
    off-diagonal blocks are all zero; None where there is none (a dense layer)."""
    o, i = W.shape
    if W[0, -1] != 0 or W[-1, 0] != 0:  # off the diagonal for every K > 1: a trained dense layer
        return None
    for K in range(math.gcd(o, i), 1, -1):
        if o % K or i % K:
            continue
        r, c = o // K, i // K
        grid = W.reshape(K, r, K, c).transpose(0, 2, 1, 3)
        off = ~np.eye(K, dtype=bool)
        if not np.any(grid[off]):
            return [
                (slice(k * r, (k + 1) * r), slice(k * c, (k + 1) * c), np.ascontiguousarray(grid[k, k]))
                for k in range(K)
            ]
    return None


class NetPass:
    """The network on any number of nodes at once, in numpy: ``ab`` gives the values and layout
    of ``export.ab_horizon_function`` (A: nx x K nx, B: nx x K nu), ``tangent`` those of
    ``export.tangent_horizon_function`` (f, df/dx, df/du), for K = the columns of X, U.

    The same batched pass as ``ab_horizon_function``, on numpy's BLAS (the module docstring);
    the values are the same to rounding (a different order of the sums). The exact tangent is a
    reverse pass: f_i = sum_j A_ij dx_j + B_ij u_j, so df_i/dh of the last hidden layer is the
    last layer's weights contracted with dx (and u), and one matrix product per hidden layer
    takes the nx rows of every node back to the input. CasADi's forward mode through the batched
    pass needs nx + nu directions: on the 10-link chain 200 ms a horizon, against 8 ms here."""

    def __init__(self, net: NetWeights):
        self.net = net
        self.act, self.dact = _ACTIVATIONS[net.activation]
        self.x_offset = np.asarray(net.x_offset, float).reshape(-1, 1)
        self.A_layers = self._layers(net.A_layers, net.nx, net.nx)
        self.B_layers = self._layers(net.B_layers, net.nx, net.nu)

    @staticmethod
    def _layers(layers: tuple, rows: int, cols: int) -> list[Layer]:
        """Each layer as a :class:`Layer`, the last layer's rows in column-major order of the
        (rows, cols) output (as ``ab_horizon_function``'s ``perm``)."""
        perm = [i * cols + j for j in range(cols) for i in range(rows)]
        out = []
        for i, (W, b) in enumerate(layers):
            if i == len(layers) - 1:
                W, b = W[perm], b[perm]
            out.append(Layer(np.asarray(W, dtype=float), np.asarray(b, dtype=float)))
        return out

    def _input(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return X if self.net.control_affine else np.vstack([X, U])

    def _forward(self, z: np.ndarray, layers: list) -> tuple[np.ndarray, list]:
        """The subnet's output (rows * cols, K) and each hidden layer's (pre-activation, value)."""
        hidden, h = [], z
        for i, layer in enumerate(layers):
            a = layer.forward(h)
            if i < len(layers) - 1:
                pre = a.copy() if self.net.activation != "tanh" else None
                h = self.act(a)
                hidden.append((pre, h))
            else:
                h = a
        return h, hidden

    def ab(self, X: np.ndarray, U: np.ndarray) -> list[np.ndarray]:
        """(A, B) at every column of X, U, in ``ab_horizon_function``'s layout."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        nx, nu, K = self.net.nx, self.net.nu, X.shape[1]
        with one_blas_thread():
            z = self._input(X, U)
            A = self._forward(z, self.A_layers)[0]
            B = self._forward(z, self.B_layers)[0]
        return [A.reshape((nx, nx * K), order="F"), B.reshape((nx, nu * K), order="F")]

    def tangent(self, X: np.ndarray, U: np.ndarray) -> list[np.ndarray]:
        """(f, df/dx, df/du) at every column of X, U, in ``tangent_horizon_function``'s layout."""
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        net, K = self.net, X.shape[1]
        nx, nu = net.nx, net.nu
        dX = offset_error(X, self.x_offset, net.wrap_indices)
        with one_blas_thread():
            z = self._input(X, U)
            f = np.zeros((nx, K))
            dz = np.zeros((K, nx, z.shape[0]))  # d f / d z at every node
            blocks = []
            for layers, v, cols in ((self.A_layers, dX, nx), (self.B_layers, U, nu)):
                out, hidden = self._forward(z, layers)
                M = out.reshape((nx, cols, K), order="F")  # M[:, :, k]: the matrix at node k
                f += np.einsum("ijk,jk->ik", M, v)
                blocks.append(M)
                dz += self._backward(layers, hidden, v, cols)
        A, B = blocks
        Jx = A.transpose(2, 0, 1) + dz[:, :, :nx]  # (K, nx, nx): A itself, through dx, and through z
        Ju = B.transpose(2, 0, 1) + (dz[:, :, nx:] if not net.control_affine else 0.0)
        return [f, Jx.transpose(1, 0, 2).reshape(nx, K * nx), Ju.transpose(1, 0, 2).reshape(nx, K * nu)]

    def _backward(self, layers: list, hidden: list, v: np.ndarray, cols: int) -> np.ndarray:
        """d(M v)_i / dz at every node (K, nx, n_in), M the subnet's (nx, cols) output."""
        nx, K = self.net.nx, v.shape[1]
        W_last = layers[-1].W  # rows (i, j) in column-major order: row i + nx j
        # df_i/dh = sum_j v_j W_last[i + nx j, :], for every node: (K, nx, H)
        G = np.tensordot(v, W_last.reshape(cols, nx, -1), axes=([0], [0]))
        for layer, (pre, h) in zip(reversed(layers[:-1]), reversed(hidden)):
            G *= self.dact(pre, h).T[:, None, :]
            G = layer.backward(G.reshape(K * nx, -1)).reshape(K, nx, -1)
        return G
