"""Trained weights -> native CasADi functions (no torch needed to load or evaluate them).

Three dynamics functions (x, u) -> xdot of the same network, differing only in their derivatives:

All compute xdot = A(x, u) (x - x_o) + B(x, u) u (x_o = 0 unless ``model.state_offset`` is set;
the ``model.wrap_offset`` angle entries of x - x_o wrapped to [-pi, pi), see ``offset_error``).

- ``structured``: df/dx = A(x, u) and df/du = B(x, u), the subnet outputs. A and B are evaluated
  on a second copy of (x, u) that is marked non-differentiable (``is_diff_in``), so CasADi's AD
  sees xdot = A x + B u with A, B constant. Second derivatives of the dynamics are then zero.
- ``autodiff``: CasADi's exact derivatives through the whole network (including dA/dx x terms).
- ``fd``: the same function differentiated by CasADi's finite differences (``fd_method``:
  forward by default, n + m extra evaluations per Jacobian; CasADi's own default, central with
  step-size adaptation, costs about twice as much for the same closed loop).

``AB`` is (x, u) -> (A, B) itself.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from snocp.problem.schema import OCPConfig, default
from snocp.util.artifacts import atomic_path

# The exported functions: the dynamics with each derivative source's Jacobian (the sources of
# snocp.problem.modes.DERIVATIVES that a network has), and the subnets' A, B alone.
FUNCTION_FILES = {
    "structured": "dynamics_structured.casadi",
    "autodiff": "dynamics_autodiff.casadi",
    "fd": "dynamics_fd.casadi",
    "AB": "AB.casadi",
}


@dataclass(frozen=True)
class NetWeights:
    """The two subnets as lists of (W, b) layers, plus the activation between layers."""

    nx: int
    nu: int
    A_layers: tuple
    B_layers: tuple
    activation: str
    x_offset: tuple
    control_affine: bool = False
    wrap_indices: tuple = ()


def weights_from_checkpoint(checkpoint: dict) -> NetWeights:
    sd = checkpoint["state_dict"]

    def layers(prefix: str) -> tuple:
        idx = sorted({int(k.split(".")[1]) for k in sd if k.startswith(prefix + ".")})
        return tuple(
            (sd[f"{prefix}.{i}.weight"].double().numpy().copy(), sd[f"{prefix}.{i}.bias"].double().numpy().copy())
            for i in idx
        )

    offset = checkpoint["model"].get("state_offset") or (0.0,) * checkpoint["nx"]
    return NetWeights(
        checkpoint["nx"],
        checkpoint["nu"],
        layers("A_net"),
        layers("B_net"),
        checkpoint["model"]["activation"],
        tuple(float(v) for v in offset),
        bool(checkpoint["model"].get("control_affine", False)),
        tuple(int(i) for i in checkpoint["model"].get("wrap_indices", ())),
    )


def offset_error(X, x_offset, wrap_indices: tuple = ()):
    """X - x_o for a state (a 1-D array or a column) or a matrix of state columns (CasADi or
    numpy), the rows in ``wrap_indices`` wrapped to [-pi, pi) (x - 2 pi floor((x + pi) / 2 pi):
    derivative 1). The wrapped form jumps by 2 pi at the antipode x_o +- pi, so f = A (x - x_o) + ...
    is continuous there only where A's column for that angle vanishes, as it does for a pendulum's
    gravity (sin theta is zero at the antipode of the upright): docs/own-system.md."""
    if isinstance(X, np.ndarray) and X.ndim == 1:
        return offset_error(X.reshape(-1, 1), x_offset, wrap_indices).ravel()
    numeric = isinstance(X, np.ndarray)
    x_o = np.asarray(x_offset, dtype=float).reshape(-1, 1)
    dX = X - x_o if numeric else X - ca.repmat(ca.DM(x_o), 1, X.size2())
    if not wrap_indices:
        return dX
    floor = np.floor if numeric else ca.floor
    rows = [dX[i : i + 1, :] for i in range(dX.shape[0])]
    for i in wrap_indices:
        rows[i] = rows[i] - 2 * np.pi * floor((rows[i] + np.pi) / (2 * np.pi))
    return np.vstack(rows) if numeric else ca.vertcat(*rows)


def _act(z: ca.MX, name: str) -> ca.MX:
    if name == "tanh":
        return ca.tanh(z)
    if name == "relu":
        return ca.fmax(z, 0)
    if name == "softplus":
        return ca.log1p(ca.exp(z))
    if name == "sigmoid":
        return 1 / (1 + ca.exp(-z))
    raise ValueError(f"unknown activation {name!r}")


def _mlp(z: ca.MX, layers: tuple, activation: str) -> ca.MX:
    for i, (W, b) in enumerate(layers):
        z = ca.mtimes(ca.DM(W), z) + ca.DM(b)
        if i < len(layers) - 1:
            z = _act(z, activation)
    return z


def _AB_expr(net: NetWeights, x: ca.MX, u: ca.MX) -> tuple[ca.MX, ca.MX]:
    z = x if net.control_affine else ca.vertcat(x, u)
    # torch reshapes row-major, CasADi column-major: reshape to the transpose, then transpose.
    A = ca.reshape(_mlp(z, net.A_layers, net.activation), net.nx, net.nx).T
    B = ca.reshape(_mlp(z, net.B_layers, net.activation), net.nu, net.nx).T
    return A, B


def ab_function(net: NetWeights) -> ca.Function:
    """(x, u) -> (A, B)."""
    x, u = ca.MX.sym("x", net.nx), ca.MX.sym("u", net.nu)
    A, B = _AB_expr(net, x, u)
    return ca.Function("AB", [x, u], [A, B], ["x", "u"], ["A", "B"])


def ab_horizon_function(net: NetWeights, horizon: int) -> ca.Function:
    """(X (nx, N), U (nu, N)) -> (A, B) at every column, with the values and layout of
    ``ab_function(net).map(N)`` (A: nx x N nx, block k = A(x_k, u_k); B: nx x N nu).

    One pass of each subnet on the whole horizon: the N matrix-vector products of a layer become
    one matrix-matrix product, computed by the BLAS that CasADi ships where it has one (the arm's
    horizon pass: 147 us against 304 us for the mapped function, docs/performance.md)."""
    N, nx, nu = horizon, net.nx, net.nu
    # CasADi's BLAS runs at one thread (snocp/__init__.py sets it before CasADi loads it).
    blas = "classic" if ca.has_blas("classic") else "reference"
    X, U = ca.MX.sym("X", nx, N), ca.MX.sym("U", nu, N)
    z = X if net.control_affine else ca.vertcat(X, U)

    def batched(layers: tuple, rows: int, cols: int):
        # The subnet's output is torch's row-major (rows, cols) matrix per column of z; permuting
        # the last layer's rows to column-major order lets one reshape lay out the N blocks.
        perm = [i * cols + j for j in range(cols) for i in range(rows)]
        h = z
        for i, (W, b) in enumerate(layers):
            if i == len(layers) - 1:
                W, b = W[perm], b[perm]
            h = ca.mtimes(ca.DM(W), h, blas) + ca.repmat(ca.DM(b), 1, N)
            if i < len(layers) - 1:
                h = _act(h, net.activation)
        return ca.reshape(h, rows, cols * N)

    return ca.Function(
        "AB_horizon", [X, U], [batched(net.A_layers, nx, nx), batched(net.B_layers, nx, nu)], ["X", "U"], ["A", "B"]
    )


def tangent_horizon_function(net: NetWeights, horizon: int) -> ca.Function:
    """(X, U) -> (f, df/dx, df/du) at every column, with the values and layout of
    ``tangent_function(dynamics_function(net, "autodiff")).map(N)``: CasADi's autodiff through
    the batched network (``ab_horizon_function``). The Jacobian of the batched xdot is block
    diagonal, so CasADi's graph colouring needs nx + nu directions for the whole horizon, each
    one batched pass (the arm: 0.82 ms against 1.93 ms mapped, docs/performance.md)."""
    N, nx, nu = horizon, net.nx, net.nu
    X, U = ca.MX.sym("X", nx, N), ca.MX.sym("U", nu, N)
    A, B = ab_horizon_function(net, N)(X, U)
    dX = offset_error(X, net.x_offset, net.wrap_indices)
    # Block k of A is A[:, k nx:(k + 1) nx], so column j of every block is A[:, j::nx].
    xdot = sum(A[:, j::nx] * ca.repmat(dX[j, :], nx, 1) for j in range(nx)) + sum(
        B[:, j::nu] * ca.repmat(U[j, :], nx, 1) for j in range(nu)
    )
    Jx, Ju = ca.jacobian(ca.vec(xdot), X), ca.jacobian(ca.vec(xdot), U)
    df_dx = ca.horzcat(*[Jx[k * nx : (k + 1) * nx, k * nx : (k + 1) * nx] for k in range(N)])
    df_du = ca.horzcat(*[Ju[k * nx : (k + 1) * nx, k * nu : (k + 1) * nu] for k in range(N)])
    return ca.Function(
        "tangent_horizon", [X, U], [xdot, ca.densify(df_dx), ca.densify(df_du)], ["X", "U"], ["f", "A", "B"]
    )


def dynamics_function(net: NetWeights, mode: str, fd_method: str = default(OCPConfig, "fd_method")) -> ca.Function:
    """(x, u) -> xdot with the derivatives of ``mode`` (structured, autodiff or fd)."""
    x, u = ca.MX.sym("x", net.nx), ca.MX.sym("u", net.nu)
    if mode == "structured":
        x_ab, u_ab = ca.MX.sym("x_ab", net.nx), ca.MX.sym("u_ab", net.nu)
        A, B = _AB_expr(net, x_ab, u_ab)
        linear = ca.Function(
            "f_frozen_AB",
            [x, u, x_ab, u_ab],
            [ca.mtimes(A, offset_error(x, net.x_offset, net.wrap_indices)) + ca.mtimes(B, u)],
            {"is_diff_in": [True, True, False, False], "never_inline": True},
        )
        return ca.Function("f_structured", [x, u], [linear(x, u, x, u)], ["x", "u"], ["xdot"])
    A, B = _AB_expr(net, x, u)
    xdot = ca.mtimes(A, offset_error(x, net.x_offset, net.wrap_indices)) + ca.mtimes(B, u)
    if mode == "autodiff":
        return ca.Function("f_autodiff", [x, u], [xdot], ["x", "u"], ["xdot"])
    if mode == "fd":
        inner = ca.Function(
            "f_net",
            [x, u],
            [xdot],
            {
                "enable_fd": True,
                "fd_method": fd_method,
                "enable_forward": False,
                "enable_reverse": False,
                "enable_jacobian": True,
                "never_inline": True,
            },
        )
        return ca.Function("f_fd", [x, u], [inner(x, u)], ["x", "u"], ["xdot"])
    raise ValueError(f"unknown mode {mode!r}")


def tangent_function(f: ca.Function) -> ca.Function:
    """(x, u) -> (f, df/dx, df/du) of a dynamics function, with the derivatives it carries
    (autodiff, or finite differences for the ``fd`` function)."""
    x, u = ca.MX.sym("x", f.size1_in(0)), ca.MX.sym("u", f.size1_in(1))
    xdot = f(x, u)
    return ca.Function(
        "f_tangent", [x, u], [xdot, ca.jacobian(xdot, x), ca.jacobian(xdot, u)], ["x", "u"], ["f", "A", "B"]
    )


def save_function(fn: ca.Function, path: str | os.PathLike) -> None:
    with atomic_path(path) as tmp:
        fn.save(str(tmp))


def export_all(
    net: NetWeights, directory: str | os.PathLike, fd_method: str = default(OCPConfig, "fd_method")
) -> dict[str, Path]:
    """Write AB.casadi and dynamics_{structured,autodiff,fd}.casadi into ``directory``."""
    directory = Path(directory)
    paths = {}
    for key, fname in FUNCTION_FILES.items():
        fn = ab_function(net) if key == "AB" else dynamics_function(net, key, fd_method)
        paths[key] = directory / fname
        save_function(fn, paths[key])
    return paths


def load_function(path: str | os.PathLike) -> ca.Function:
    return ca.Function.load(str(path))


WEIGHTS_FILE = "weights.npz"  # the NetWeights, so that loading an export needs no torch


def save_weights(net: NetWeights, path: str | os.PathLike) -> None:
    """Write ``net`` as plain arrays (``load_weights`` reads them back without torch)."""
    arrays = {
        "nx": np.array(net.nx),
        "nu": np.array(net.nu),
        "activation": np.array(net.activation),
        "x_offset": np.array(net.x_offset, float),
        "control_affine": np.array(net.control_affine),
        "wrap_indices": np.array(net.wrap_indices, int),
        "A_depth": np.array(len(net.A_layers)),
        "B_depth": np.array(len(net.B_layers)),
    }
    for name, layers in (("A", net.A_layers), ("B", net.B_layers)):
        for i, (W, b) in enumerate(layers):
            arrays[f"{name}_W{i}"], arrays[f"{name}_b{i}"] = W, b
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def weights_of(export_dir: str | os.PathLike, checkpoint: dict | None = None) -> NetWeights | None:
    """The network of an export (its ``weights.npz``, no torch), else of ``checkpoint``, else None."""
    path = Path(export_dir) / WEIGHTS_FILE
    if path.exists():
        return load_weights(path)
    return weights_from_checkpoint(checkpoint) if checkpoint is not None else None


def load_weights(path: str | os.PathLike) -> NetWeights:
    with np.load(path) as z:

        def layers(name: str) -> tuple:
            return tuple((z[f"{name}_W{i}"].copy(), z[f"{name}_b{i}"].copy()) for i in range(int(z[f"{name}_depth"])))

        return NetWeights(
            int(z["nx"]),
            int(z["nu"]),
            layers("A"),
            layers("B"),
            str(z["activation"]),
            tuple(float(v) for v in z["x_offset"]),
            bool(z["control_affine"]),
            tuple(int(i) for i in z["wrap_indices"]),
        )


def generate_c(net: NetWeights, directory: str | os.PathLike, name: str = "snocp_dynamics") -> Path:
    """Write C code (``<name>.c`` and ``<name>.h``) for the structured dynamics.

    Functions in the file: ``f`` (x, u) -> xdot; ``AB`` (x, u) -> (A, B); ``f_jac``
    (x, u) -> (xdot, df/dx, df/du), which for the structured model is (xdot, A, B) from one
    forward pass. Compile with e.g. ``gcc -O2 -shared -fPIC <name>.c -o <name>.so`` and load with
    ``casadi.external`` or call from C.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    x, u = ca.MX.sym("x", net.nx), ca.MX.sym("u", net.nu)
    f = dynamics_function(net, "structured")
    y = f(x, u)
    f_c = ca.Function("f", [x, u], [y], ["x", "u"], ["xdot"])
    f_jac = ca.Function("f_jac", [x, u], [y, ca.jacobian(y, x), ca.jacobian(y, u)], ["x", "u"], ["xdot", "A", "B"])
    ab = ab_function(net)
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    for fn in (f_c, ab, f_jac):
        gen.add(fn)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:  # then rename both files into place
        gen.generate(tmp + "/")
        for ext in (".h", ".c"):
            os.replace(Path(tmp) / f"{name}{ext}", directory / f"{name}{ext}")
    return directory / f"{name}.c"
