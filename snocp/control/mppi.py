"""Sampling-based MPC (MPPI, via the pytorch-mppi library) on the same learned model.

The paper's foil: no derivatives at all, K sampled control sequences rolled out through the
learned torch network every step. Same running and terminal cost as the OCP, same control
bounds; the state bounds enter as a penalty (MPPI has no constraints; ``bound_penalty`` per
unit of violation). Settings come from the ``mppi`` section of the problem file
(``snocp.problem.modes`` builds the controller from it). Exposes the interface the evaluation uses:
``reset(goal)``, ``__call__(x) -> u``, ``records``, ``consecutive_failures``.

Besides samples, temperature, noise, horizon and seed, the controller takes pytorch-mppi's
other knobs, each a field of the ``mppi`` section of the same name (each default is plain MPPI;
``docs/studies/mppi.md`` says what they did on the shipped problems, ``benchmarks/mppi_tuning.py``
sweeps them):

- ``terminal_weight``: multiplies the OCP's terminal cost (pytorch-mppi's README: a terminal
  cost that scales with the horizon helps a trajectory that gets close to the goal but never
  reaches it);
- ``variant``: ``"mppi"``, ``"smppi"`` (smooth MPPI: noise on the control's rate, with
  ``w_action_seq_cost`` on its differences and ``delta_t``) or ``"kmppi"`` (kernel-interpolated
  MPPI: ``num_support_pts`` control points, default half the horizon, an RBF kernel of width
  ``kernel_sigma`` steps);
- ``sample_null_action``, ``noise_abs_cost``: passed through;
- ``iterations``: MPPI updates per control step (the later ones refine the nominal sequence
  without shifting it, as pytorch-mppi's ``command(..., shift_nominal_trajectory=False)``);
  the compute per step is ``iterations x num_samples x horizon`` model rows.

The OCP's built-in quadratic cost (wrapped angles included) is evaluated in torch when a check
at random points shows the torch form equals the CasADi cost (the same numbers, 2-3x faster
steps); any other cost goes through CasADi as before (``torch_cost=False`` forces CasADi; not a
problem-file field, as it changes no number).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
import torch

from snocp.control.mpc import StepRecord
from snocp.control.ocp import OCPSpec
from snocp.problem import MPPI_VARIANTS as VARIANTS
from snocp.problem import MPPIConfig, kmppi_support_pts

Tensor = torch.Tensor
StageCost = Callable[[Tensor, Tensor, Tensor], Tensor]  # (x, u, goal) -> l, batched over rows
TerminalCost = Callable[[Tensor, Tensor], Tensor]  # (x, goal) -> m
Rollout = Callable[[Tensor, Tensor], Tensor]  # pytorch-mppi's (x, u) -> x+, (x, u) -> cost, (states, actions) -> cost


def _torch_quadratic(spec: OCPSpec) -> tuple[StageCost, TerminalCost] | None:
    """(stage, terminal) torch functions of the spec's cost (:meth:`Cost.torch_terms`), or None if
    it has none or they do not equal the CasADi cost at random points."""
    cost = spec.objective
    terms = cost.torch_terms()
    if terms is None:
        return None
    stage, terminal = terms
    nx, nu = spec.nx, spec.nu
    rng = np.random.default_rng(0)
    X, U, G = rng.normal(scale=3.0, size=(64, nx)), rng.normal(size=(64, nu)), rng.normal(size=nx)
    t = lambda a: torch.from_numpy(a)
    ok = np.allclose(
        stage(t(X), t(U), t(G)).numpy(), cost.stage_batch(X, U, G), rtol=1e-10, atol=1e-12
    ) and np.allclose(terminal(t(X), t(G)).numpy(), cost.terminal_batch(X, G), rtol=1e-10, atol=1e-12)
    return (stage, terminal) if ok else None


class MPPIController:
    def __init__(
        self,
        spec: OCPSpec,
        model: torch.nn.Module,
        num_samples: int,
        lambda_: float,
        noise_sigma: tuple,
        horizon: int,
        seed: int = MPPIConfig.seed,
        bound_penalty: float = MPPIConfig.bound_penalty,
        terminal_weight: float = MPPIConfig.terminal_weight,
        variant: str = MPPIConfig.variant,
        sample_null_action: bool = MPPIConfig.sample_null_action,
        noise_abs_cost: bool = MPPIConfig.noise_abs_cost,
        iterations: int = MPPIConfig.iterations,
        w_action_seq_cost: float = MPPIConfig.w_action_seq_cost,
        delta_t: float = MPPIConfig.delta_t,
        num_support_pts: int | None = MPPIConfig.num_support_pts,
        kernel_sigma: float = MPPIConfig.kernel_sigma,
        torch_cost: bool = True,
    ):
        """The defaults of the problem's settings are the schema's (``snocp.problem.MPPIConfig``)."""
        from pytorch_mppi import mppi as _lib

        if variant not in VARIANTS:
            raise ValueError(f"mppi variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")
        if iterations < 1:
            raise ValueError(f"mppi iterations: expected >= 1, got {iterations}")
        self.spec, self.model, self.seed, self.iterations = spec, model, seed, int(iterations)
        self.num_samples, self.horizon = int(num_samples), int(horizon)
        # The settings as given (what the problem file's mppi section set; tests and reports read them).
        self.lambda_, self.noise_sigma, self.variant = float(lambda_), tuple(noise_sigma), variant
        self.terminal_weight, self.bound_penalty = float(terminal_weight), float(bound_penalty)
        self.sample_null_action, self.noise_abs_cost = bool(sample_null_action), bool(noise_abs_cost)
        self.w_action_seq_cost, self.delta_t = float(w_action_seq_cost), float(delta_t)
        self.kernel_sigma = float(kernel_sigma)
        self.num_support_pts = kmppi_support_pts(num_support_pts, self.horizon)
        fast = _torch_quadratic(spec) if torch_cost else None
        self.torch_cost = fast is not None
        self.goal_t = torch.zeros(spec.nx, dtype=torch.float64)
        dynamics, running_cost, terminal_cost = self._rollout_functions(fast, bound_penalty, terminal_weight)
        common = dict(
            num_samples=self.num_samples,
            horizon=self.horizon,
            lambda_=lambda_,
            terminal_state_cost=terminal_cost,
            sample_null_action=sample_null_action,
            noise_abs_cost=noise_abs_cost,
        )
        sigma = torch.diag(torch.tensor(noise_sigma, dtype=torch.float64) ** 2)
        self._make = self._sampler(
            _lib, dynamics, running_cost, sigma, common, w_action_seq_cost, delta_t, kernel_sigma
        )
        self.mppi = self._make()
        self.records: list[StepRecord] = []
        self.consecutive_failures = 0

    def _rollout_functions(
        self, fast: tuple[StageCost, TerminalCost] | None, bound_penalty: float, terminal_weight: float
    ) -> tuple[Rollout, Rollout, Rollout]:
        """pytorch-mppi's dynamics (an Euler step of the torch model), running cost (the OCP's
        stage cost plus the state-bound penalty) and terminal cost (the OCP's, times
        ``terminal_weight``), towards the goal ``self.goal_t`` of the episode; ``fast``: the torch
        form of the cost (:func:`_torch_quadratic`), else CasADi's."""
        spec, model, dt = self.spec, self.model, self.spec.dt
        cost = spec.objective
        lo = torch.tensor([v if np.isfinite(v) else -1e9 for v in spec.x_lower], dtype=torch.float64)
        hi = torch.tensor([v if np.isfinite(v) else 1e9 for v in spec.x_upper], dtype=torch.float64)

        def dynamics(x: Tensor, u: Tensor) -> Tensor:
            with torch.no_grad():
                return x + dt * model(x, u)

        def running_cost(x: Tensor, u: Tensor) -> Tensor:
            viol = torch.relu(x - hi) + torch.relu(lo - x)
            if fast is not None:
                stage = fast[0](x, u, self.goal_t)
            else:
                stage = torch.from_numpy(cost.stage_batch(x.numpy(), u.numpy(), self.goal_t.numpy()))
            return stage + bound_penalty * viol.sum(-1)

        def terminal_cost(states: Tensor, actions: Tensor) -> Tensor:
            last = states[..., -1, :]
            if fast is not None:
                m = fast[1](last, self.goal_t)
            else:
                m = torch.from_numpy(cost.terminal_batch(last.reshape(-1, spec.nx).numpy(), self.goal_t.numpy()))
                m = m.reshape(last.shape[:-1])
            return (terminal_weight * m).squeeze(0)

        return dynamics, running_cost, terminal_cost

    def _sampler(
        self,
        lib: ModuleType,
        dynamics: Rollout,
        running_cost: Rollout,
        sigma: Tensor,
        common: dict,
        w_action_seq_cost: float,
        delta_t: float,
        kernel_sigma: float,
    ) -> Callable[[], Any]:
        """A function that makes a fresh pytorch-mppi controller of the variant (at every reset)."""
        spec = self.spec
        u_lo = torch.tensor(spec.u_lower, dtype=torch.float64)
        u_hi = torch.tensor(spec.u_upper, dtype=torch.float64)
        if self.variant == "mppi":
            return lambda: lib.MPPI(dynamics, running_cost, spec.nx, sigma, u_min=u_lo, u_max=u_hi, **common)
        if self.variant == "smppi":
            # The sampled control is the action's rate; its bounds allow crossing the box in one step.
            rate = (u_hi - u_lo) / delta_t
            return lambda: lib.SMPPI(
                dynamics,
                running_cost,
                spec.nx,
                sigma,
                u_min=-rate,
                u_max=rate,
                action_min=u_lo,
                action_max=u_hi,
                w_action_seq_cost=w_action_seq_cost,
                delta_t=delta_t,
                **common,
            )
        kernel = lib.RBFKernel(sigma=kernel_sigma)
        return lambda: lib.KMPPI(
            dynamics,
            running_cost,
            spec.nx,
            sigma,
            u_min=u_lo,
            u_max=u_hi,
            num_support_pts=self.num_support_pts,
            kernel=kernel,
            **common,
        )

    @property
    def rollouts_per_step(self) -> int:
        """Model rows evaluated per control step: iterations x samples x horizon."""
        return self.iterations * self.num_samples * self.horizon

    def reset(self, goal: np.ndarray) -> None:
        torch.manual_seed(self.seed)
        self.goal_t = torch.as_tensor(np.asarray(goal, float), dtype=torch.float64)
        self.mppi = self._make()
        self.records = []
        self.consecutive_failures = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        xt = torch.as_tensor(np.asarray(x, float), dtype=torch.float64)
        u = self.mppi.command(xt)
        for _ in range(self.iterations - 1):
            u = self.mppi.command(xt, shift_nominal_trajectory=False)
        u = u.numpy().reshape(self.spec.nu)
        ok = bool(np.all(np.isfinite(u)))
        u = np.clip(u if ok else np.zeros(self.spec.nu), self.spec.u_lower, self.spec.u_upper)
        dt = time.perf_counter() - t0
        self.consecutive_failures = 0 if ok else self.consecutive_failures + 1
        self.records.append(
            StepRecord(
                x=np.asarray(x, float).copy(),
                u=u.copy(),
                step_time=dt,
                solver_time=dt,
                iterations=0,
                status="mppi" if ok else "NonFinite",
                fallback=not ok,
                solves=1,
            )
        )
        return u
