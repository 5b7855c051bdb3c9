"""Stand-in for a real machine that snocp has no simulator of: a geared motor lifting an arm.

In a real deployment this file is the hardware: ``Machine.read()`` would read the encoders and
``Machine.apply(u)`` would send the motor command. snocp never sees this code; it sees only the
log that ``record_log.py`` writes, and the controller is driven by ``drive.py``'s own loop.

    theta_ddot = -(g / l) sin(theta) - damping theta_dot + gain u,     u the motor command in [-1, 1]

State (theta [rad], theta_dot [rad/s]), sampled every DT = 0.02 s.
"""

from __future__ import annotations

import numpy as np

DT = 0.02
G_OVER_L, DAMPING, GAIN = 9.81 / 0.5, 1.5, 40.0


class Machine:
    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros(2)

    def start(self, x0) -> None:
        self.x = np.asarray(x0, dtype=float).copy()

    def read(self) -> np.ndarray:
        return self.x + self.rng.normal(0.0, 1e-4, 2)  # encoder noise

    def apply(self, u) -> None:
        """Hold the command for one sample period (fine internal steps, as physics would)."""
        u = float(np.clip(np.asarray(u).reshape(-1)[0], -1.0, 1.0))
        h = DT / 10
        for _ in range(10):
            th, thd = self.x
            self.x = self.x + h * np.array([thd, -G_OVER_L * np.sin(th) - DAMPING * thd + GAIN * u])
