"""Record the log snocp learns from: random motor commands on the machine, written as CSV.

    python record_log.py [N_TRAJECTORIES]      ->  log.csv beside this file

Columns: traj, t, theta, theta_dot, u (the command applied from this row's sample to the next).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
from machine import DT, Machine

STEPS = 150


LOG = Path(__file__).with_name("log.csv")


def main(n: int = 200, path: Path = LOG) -> Path:
    rng = np.random.default_rng(0)
    m = Machine(seed=1)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["traj", "t", "theta", "theta_dot", "u"])
        for k in range(n):
            m.start(rng.uniform([-2.0, -4.0], [2.0, 4.0]))
            u = 0.0
            for i in range(STEPS):
                if i % 5 == 0:  # each command held 0.1 s
                    u = rng.uniform(-1.0, 1.0)
                x = m.read()
                w.writerow([k, f"{i * DT:.4f}", f"{x[0]:.6f}", f"{x[1]:.6f}", f"{u:.6f}"])
                m.apply(u)
    return path


if __name__ == "__main__":
    print(main(int(sys.argv[1]) if len(sys.argv) > 1 else 200))
