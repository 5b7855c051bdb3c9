"""Sampling-based MPC (MPPI, via the pytorch-mppi library) on the same learned model.

The paper's foil: no derivatives at all, K sampled control sequences rolled out through the
learned torch network every step. Same running and terminal cost as the OCP, same control
bounds; the state bounds enter as a penalty (MPPI has no constraints). Settings come from the
``mppi`` section of the problem file. Exposes the interface the evaluation uses:
``reset(goal)``, ``__call__(x) -> u``, ``records``, ``consecutive_failures``.
"""
from __future__ import annotations

import time

import numpy as np
import torch

from snocp.mpc import StepRecord
from snocp.ocp import OCPSpec


class MPPIController:
    def __init__(self, spec: OCPSpec, model: torch.nn.Module, num_samples: int, lambda_: float,
                 noise_sigma: tuple, horizon: int, seed: int = 0, bound_penalty: float = 1e3):
        from pytorch_mppi import MPPI

        self.spec, self.model, self.seed = spec, model, seed
        dt = spec.dt
        cost = spec.objective
        lo = torch.tensor([v if np.isfinite(v) else -1e9 for v in spec.x_lower], dtype=torch.float64)
        hi = torch.tensor([v if np.isfinite(v) else 1e9 for v in spec.x_upper], dtype=torch.float64)
        self.goal_t = torch.zeros(spec.nx, dtype=torch.float64)

        def dynamics(x, u):
            with torch.no_grad():
                return x + dt * model(x, u)

        def running_cost(x, u):
            viol = torch.relu(x - hi) + torch.relu(lo - x)
            stage = cost.stage_batch(x.numpy(), u.numpy(), self.goal_t.numpy())
            return torch.from_numpy(stage) + bound_penalty * viol.sum(-1)

        def terminal_cost(states, actions):
            last = states[..., -1, :]
            m = cost.terminal_batch(last.reshape(-1, spec.nx).numpy(), self.goal_t.numpy())
            return torch.from_numpy(m).reshape(last.shape[:-1]).squeeze(0)

        self._make = lambda: MPPI(dynamics, running_cost, spec.nx, torch.diag(torch.tensor(noise_sigma, dtype=torch.float64) ** 2),
                                  num_samples=num_samples, horizon=horizon, lambda_=lambda_,
                                  u_min=torch.tensor(spec.u_lower, dtype=torch.float64),
                                  u_max=torch.tensor(spec.u_upper, dtype=torch.float64),
                                  terminal_state_cost=terminal_cost)
        self.mppi = self._make()
        self.records: list[StepRecord] = []
        self.consecutive_failures = 0

    def reset(self, goal: np.ndarray) -> None:
        torch.manual_seed(self.seed)
        self.goal_t = torch.as_tensor(np.asarray(goal, float), dtype=torch.float64)
        self.mppi = self._make()
        self.records = []
        self.consecutive_failures = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        u = self.mppi.command(torch.as_tensor(np.asarray(x, float), dtype=torch.float64)).numpy().reshape(self.spec.nu)
        ok = bool(np.all(np.isfinite(u)))
        u = np.clip(u if ok else np.zeros(self.spec.nu), self.spec.u_lower, self.spec.u_upper)
        dt = time.perf_counter() - t0
        self.consecutive_failures = 0 if ok else self.consecutive_failures + 1
        self.records.append(StepRecord(x=np.asarray(x, float).copy(), u=u.copy(), step_time=dt, solver_time=dt,
                                       iterations=0, status="mppi" if ok else "NonFinite", fallback=not ok, solves=1))
        return u
