"""The structured dynamics network: xdot = A(x, u) (x - x_o) + B(x, u) u.

Two parallel subnets read (x, u). The A-subnet's last layer has N*N outputs, reshaped
row-major into A (N x N); the B-subnet's has N*M outputs, reshaped into B (N x M). The fixed
offset x_o is zero in the paper's form. It matters because A learns a *secant* through x_o,
not a tangent: with gravity sin(theta) = (sin(theta)/theta) theta, A holds sin(theta)/theta,
which equals the Jacobian only near theta = 0. Placing x_o at the state where the controller
must be accurate (the cart-pole's upright) makes A the Jacobian there. df/dx is still A.
With ``control_affine`` the subnets read x only (A(x), B(x)): for the control-affine plants
here this loses nothing, makes B exactly df/du and the A/B split unique. With ``wrap_indices``
(angle states) those entries of x - x_o are wrapped to [-pi, pi): the same upright reached by
swinging the other way (theta = -pi for x_o = +pi) is then no offset away instead of a full turn,
and A is a local secant there as at +pi (the subnets still read the raw angle).

With ``normalize`` (``model.normalize``) the subnets are trained in scaled coordinates:
A = A_0 + S_A * net_A((z - mu) / sigma), B likewise, with mu, sigma the subnets' input statistics
and A_0, B_0 the least-squares linear model of the training data (``linear_normalization``), S_A,
S_B the scale of what it leaves unexplained. The subnets then learn a correction of order one
around the best linear model instead of raw entries that differ by orders of magnitude between
rows. The transformation is affine on the first and last layers, so ``fold_normalization``
writes the trained net as a plain one with the same A, B, which is what the checkpoint's
``state_dict`` and the export hold.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from snocp.problem.schema import ModelConfig, default

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "softplus": nn.Softplus, "sigmoid": nn.Sigmoid}


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), ACTIVATIONS[activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


NORMALIZATION = ("in_shift", "in_scale", "A_shift", "A_scale", "B_shift", "B_scale")


def _register_normalization(module: nn.Module, n_in: int, nx: int, nu: int) -> None:
    """The identity normalization's buffers (``set_normalization`` fills them)."""
    for name, n, v in (
        ("in_shift", n_in, 0.0),
        ("in_scale", n_in, 1.0),
        ("A_shift", nx * nx, 0.0),
        ("A_scale", nx * nx, 1.0),
        ("B_shift", nx * nu, 0.0),
        ("B_scale", nx * nu, 1.0),
    ):
        module.register_buffer(name, torch.full((n,), v, dtype=torch.float64))


def _normalized(module: nn.Module, z: torch.Tensor, net: nn.Module, which: str) -> torch.Tensor:
    """net's raw output, or shift + scale * net((z - in_shift) / in_scale) with ``normalize``."""
    if not module.normalize:
        return net(z)
    out = net((z - module.in_shift) / module.in_scale)
    return getattr(module, f"{which}_shift") + getattr(module, f"{which}_scale") * out


class StructuredDynamics(nn.Module):
    """f(x, u) = A(x, u) (x - x_o) + B(x, u) u with A, B the outputs of two subnets."""

    def __init__(
        self,
        nx: int,
        nu: int,
        hidden: tuple[int, ...] = default(ModelConfig, "hidden"),
        activation: str = default(ModelConfig, "activation"),
        state_offset: tuple | None = default(ModelConfig, "state_offset"),
        control_affine: bool = default(ModelConfig, "control_affine"),
        wrap_indices: tuple = default(ModelConfig, "wrap_indices"),
        normalize: bool = default(ModelConfig, "normalize"),
    ):
        super().__init__()
        self.nx, self.nu, self.control_affine, self.normalize = nx, nu, control_affine, bool(normalize)
        offset = torch.zeros(nx) if state_offset is None else torch.tensor(state_offset, dtype=torch.float64)
        self.register_buffer("x_offset", offset.reshape(nx))
        self.wrap_indices = tuple(int(i) for i in wrap_indices)
        self.hidden, self.activation = tuple(hidden), activation
        n_in = nx if control_affine else nx + nu
        self.A_net = mlp(n_in, self.hidden, nx * nx, activation)
        self.B_net = mlp(n_in, self.hidden, nx * nu, activation)
        if self.normalize:
            _register_normalization(self, n_in, nx, nu)

    def AB(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A (batch, N, N) and B (batch, N, M) at (x, u)."""
        z = x if self.control_affine else torch.cat([x, u], dim=-1)
        A = _normalized(self, z, self.A_net, "A").reshape(*z.shape[:-1], self.nx, self.nx)
        B = _normalized(self, z, self.B_net, "B").reshape(*z.shape[:-1], self.nx, self.nu)
        return A, B

    def set_normalization(self, stats: dict) -> None:
        """Fill the normalization buffers from ``linear_normalization``'s dict."""
        for name in NORMALIZATION:
            getattr(self, name).copy_(torch.as_tensor(stats[name], dtype=torch.float64).reshape(-1))

    def offset_error(self, x: torch.Tensor) -> torch.Tensor:
        """x - x_o, with the ``wrap_indices`` entries wrapped to [-pi, pi)."""
        dx = x - self.x_offset
        if not self.wrap_indices:
            return dx
        wrapped = dx - 2 * math.pi * torch.floor((dx + math.pi) / (2 * math.pi))
        mask = torch.zeros(self.nx, dtype=torch.bool, device=x.device)
        mask[list(self.wrap_indices)] = True
        return torch.where(mask, wrapped, dx)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        A, B = self.AB(x, u)
        return (A @ self.offset_error(x).unsqueeze(-1)).squeeze(-1) + (B @ u.unsqueeze(-1)).squeeze(-1)


class _StackedMLP(nn.Module):
    """K MLPs of one shape evaluated together: weights (K, out, in). Input (batch, in), shared by
    the members, or (K, batch, in), one per member; output (K, batch, out)."""

    def __init__(self, nets: list[nn.Sequential]):
        super().__init__()
        linears = [[m for m in net if isinstance(m, nn.Linear)] for net in nets]
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([ls[i].weight.detach() for ls in linears])) for i in range(len(linears[0]))]
        )
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([ls[i].bias.detach() for ls in linears])) for i in range(len(linears[0]))]
        )
        self.act = type(next(m for m in nets[0] if not isinstance(m, nn.Linear)))() if len(linears[0]) > 1 else None

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        for i, (W, b) in enumerate(zip(self.weights, self.biases)):
            if z.dim() == 2:
                z = z.expand(W.shape[0], *z.shape)
            z = torch.baddbmm(b[:, None, :], z, W.transpose(1, 2))
            if i < len(self.weights) - 1:
                z = self.act(z)
        return z


class EnsembleDynamics(nn.Module):
    """K structured models trained side by side (``model.ensemble``), each from its own random
    initialisation, on the same batches, each with its own loss (the mean of the members' losses:
    the members do not see each other). ``forward`` gives every member's xdot, (K, batch, N).

    The ensemble's prediction is the members' mean, and the mean of K structured models is one
    structured model: A = mean_k A_k, B = mean_k B_k, so xdot = A (x - x_o) + B u keeps the form the
    structured SQP needs. ``merged()`` writes it as a single StructuredDynamics whose subnets are
    K times as wide (first layers stacked, hidden-to-hidden layers block-diagonal, the last layer
    averaging), so the export, the MPC and every checkpoint reader work unchanged."""

    def __init__(
        self,
        k: int,
        nx: int,
        nu: int,
        hidden: tuple[int, ...] = default(ModelConfig, "hidden"),
        activation: str = default(ModelConfig, "activation"),
        state_offset: tuple | None = default(ModelConfig, "state_offset"),
        control_affine: bool = default(ModelConfig, "control_affine"),
        wrap_indices: tuple = default(ModelConfig, "wrap_indices"),
        normalize: bool = default(ModelConfig, "normalize"),
    ):
        super().__init__()
        self.k = k
        members = [
            StructuredDynamics(nx, nu, hidden, activation, state_offset, control_affine, wrap_indices) for _ in range(k)
        ]
        self.register_buffer("x_offset", members[0].x_offset.clone())
        self.wrap_indices = members[0].wrap_indices
        self.nx, self.nu, self.control_affine, self.normalize = nx, nu, control_affine, bool(normalize)
        self.hidden, self.activation = tuple(hidden), activation
        self.A_net = _StackedMLP([m.A_net for m in members])
        self.B_net = _StackedMLP([m.B_net for m in members])
        if self.normalize:  # one normalization for all members, so their mean folds as one net's
            _register_normalization(self, nx if control_affine else nx + nu, nx, nu)

    set_normalization = StructuredDynamics.set_normalization

    def AB(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's A (K, batch, N, N) and B (K, batch, N, M)."""
        if self.control_affine:
            z = x
        else:
            z = torch.cat([x, u.expand(*x.shape[:-1], u.shape[-1])], dim=-1)
        A, B = _normalized(self, z, self.A_net, "A"), _normalized(self, z, self.B_net, "B")
        return A.reshape(*A.shape[:-1], self.nx, self.nx), B.reshape(*B.shape[:-1], self.nx, self.nu)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        A, B = self.AB(x, u)
        dx = StructuredDynamics.offset_error(self, x)
        return (A @ dx.unsqueeze(-1)).squeeze(-1) + (B @ u.unsqueeze(-1)).squeeze(-1)

    def merged_state_dict(self) -> dict:
        """The state_dict of the equivalent wide StructuredDynamics (``merged``), the normalization
        folded in."""
        shared = {"x_offset": self.x_offset.detach()}
        if self.normalize:
            shared.update({name: getattr(self, name).detach() for name in NORMALIZATION})
        members = []
        for k in range(self.k):
            member = dict(shared)
            for name, net in (("A_net", self.A_net), ("B_net", self.B_net)):
                for i, (W, b) in enumerate(zip(net.weights, net.biases)):
                    member[f"{name}.{2 * i}.weight"], member[f"{name}.{2 * i}.bias"] = W[k].detach(), b[k].detach()
            members.append(member)
        out = average_state_dicts(members)
        return fold_normalization(out) if self.normalize else out

    def merged_hidden(self) -> tuple[int, ...]:
        return tuple(self.k * h for h in self.hidden)

    def merged(self) -> StructuredDynamics:
        m = StructuredDynamics(
            self.nx,
            self.nu,
            self.merged_hidden(),
            self.activation,
            tuple(self.x_offset.tolist()),
            self.control_affine,
            self.wrap_indices,
        ).to(self.x_offset.dtype)
        m.load_state_dict(self.merged_state_dict())
        return m


class EnsembleMean(nn.Module):
    """The members' mean as a model (forward and AB as StructuredDynamics's): what the MPC sees."""

    def __init__(self, ensemble: EnsembleDynamics):
        super().__init__()
        self.ensemble = ensemble

    def AB(self, x, u):
        A, B = self.ensemble.AB(x, u)
        return A.mean(0), B.mean(0)

    def forward(self, x, u):
        return self.ensemble(x, u).mean(0)


def average_state_dicts(states: list[dict]) -> dict:
    """K StructuredDynamics state_dicts of one shape as the state_dict of one net K times as wide
    whose A, B (and so f) are the members' mean: each subnet's first layer stacked (every member
    reads the input), its hidden-to-hidden layers block-diagonal, its last layer averaging. The
    other entries (x_offset, a normalization the members share) are the first member's."""
    K = len(states)
    out = {k: v.detach().clone() for k, v in states[0].items() if not k.startswith(("A_net.", "B_net."))}
    for net in ("A_net", "B_net"):
        layers = sorted({int(k.split(".")[1]) for k in states[0] if k.startswith(net + ".")})
        for j, i in enumerate(layers):
            W = torch.stack([s[f"{net}.{i}.weight"].detach() for s in states])  # (K, out, in)
            b = torch.stack([s[f"{net}.{i}.bias"].detach() for s in states])
            if j == len(layers) - 1:  # the last layer averages the members
                Wm = (W / K).permute(1, 0, 2).reshape(W.shape[1], -1) if len(layers) > 1 else W.mean(0)
                bm = b.mean(0)
            elif j == 0:  # every member reads the input: stack the rows
                Wm, bm = W.reshape(-1, W.shape[-1]), b.reshape(-1)
            else:  # hidden to hidden: block-diagonal
                Wm, bm = torch.block_diag(*W), b.reshape(-1)
            out[f"{net}.{i}.weight"], out[f"{net}.{i}.bias"] = Wm.clone(), bm.clone()
    return out


def fold_normalization(state: dict) -> dict:
    """A normalized model's state_dict as a plain StructuredDynamics's with the same A, B: the input
    scaling folded into each subnet's first layer, the output shift and scale into its last."""
    out = {k: v.detach().clone() for k, v in state.items() if k not in NORMALIZATION}
    shift, scale = state["in_shift"], state["in_scale"]
    for net in ("A", "B"):
        layers = sorted({int(k.split(".")[1]) for k in state if k.startswith(f"{net}_net.")})
        first, last = f"{net}_net.{layers[0]}", f"{net}_net.{layers[-1]}"
        W, b = out[f"{first}.weight"], out[f"{first}.bias"]  # W ((z - shift) / scale) + b
        out[f"{first}.weight"], out[f"{first}.bias"] = W / scale, b - W @ (shift / scale)
        s_out, c_out = state[f"{net}_scale"], state[f"{net}_shift"]
        W, b = out[f"{last}.weight"], out[f"{last}.bias"]  # c + s * (W h + b)
        out[f"{last}.weight"], out[f"{last}.bias"] = s_out[:, None] * W, c_out + s_out * b
    return out


def linear_normalization(
    x: torch.Tensor,
    u: torch.Tensor,
    xdot: torch.Tensor,
    dx: torch.Tensor,
    control_affine: bool,
    zero_A_columns: tuple = (),
) -> dict:
    """The normalization of ``model.normalize`` from training samples: the subnets' input mean and
    std; A_0, B_0 of the least-squares fit xdot = A_0 dx + B_0 u (dx = x - x_o); and per entry
    S_A[i, j] = r_i / (std(dx_j) sqrt(N + M)) (S_B with std(u_j)), r_i the fit's residual std in
    row i, so that order-one subnet outputs explain about the residual. The ``zero_A_columns`` of
    A_0 and S_A are 0 (the fit without them), so those columns of A are 0 whatever the subnet says,
    in training and in the folded net (their last-layer rows fold to zero)."""
    z = x if control_affine else torch.cat([x, u], dim=-1)
    nx = x.shape[1]
    keep = torch.ones(nx + u.shape[1], dtype=torch.bool)
    keep[list(zero_A_columns)] = False
    reg = torch.cat([dx, u], dim=-1)
    theta = torch.zeros(xdot.shape[1], reg.shape[1], dtype=reg.dtype)
    # gelsd (SVD): rank-safe like the default gelsy, and bitwise reproducible across processes
    # (gelsy's results differed at the rounding level from one process to the next)
    theta[:, keep] = torch.linalg.lstsq(reg[:, keep], xdot, driver="gelsd").solution.T  # xdot ~ reg theta^T
    residual = (xdot - reg @ theta.T).std(dim=0)
    spread = reg.std(dim=0).clamp_min(1e-8)
    scale = residual.clamp_min(1e-8)[:, None] / spread[None, :] / math.sqrt(int(keep.sum()))
    scale = scale * keep[None, :].to(scale.dtype)
    return {
        "in_shift": z.mean(dim=0),
        "in_scale": z.std(dim=0).clamp_min(1e-8),
        "A_shift": theta[:, :nx].reshape(-1),
        "A_scale": scale[:, :nx].reshape(-1),
        "B_shift": theta[:, nx:].reshape(-1),
        "B_scale": scale[:, nx:].reshape(-1),
    }
