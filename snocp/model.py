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
"""
from __future__ import annotations

import math

import torch
from torch import nn

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "softplus": nn.Softplus, "sigmoid": nn.Sigmoid}


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), ACTIVATIONS[activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class StructuredDynamics(nn.Module):
    """f(x, u) = A(x, u) (x - x_o) + B(x, u) u with A, B the outputs of two subnets."""

    def __init__(self, nx: int, nu: int, hidden: tuple[int, ...] = (64, 64), activation: str = "tanh",
                 state_offset: tuple | None = None, control_affine: bool = False, wrap_indices: tuple = ()):
        super().__init__()
        self.nx, self.nu, self.control_affine = nx, nu, control_affine
        offset = torch.zeros(nx) if state_offset is None else torch.tensor(state_offset, dtype=torch.float64)
        self.register_buffer("x_offset", offset.reshape(nx))
        self.wrap_indices = tuple(int(i) for i in wrap_indices)
        self.hidden, self.activation = tuple(hidden), activation
        n_in = nx if control_affine else nx + nu
        self.A_net = mlp(n_in, self.hidden, nx * nx, activation)
        self.B_net = mlp(n_in, self.hidden, nx * nu, activation)

    def AB(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A (batch, N, N) and B (batch, N, M) at (x, u)."""
        z = x if self.control_affine else torch.cat([x, u], dim=-1)
        A = self.A_net(z).reshape(*z.shape[:-1], self.nx, self.nx)
        B = self.B_net(z).reshape(*z.shape[:-1], self.nx, self.nu)
        return A, B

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
