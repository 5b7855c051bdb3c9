"""Drive the machine with the controller learned from its log, in the user's own loop.

    python drive.py            (after: python record_log.py && snocp train lift.yaml)

snocp builds nothing that needs a plant: the model comes from the log, the MPC runs on it, and
this loop reads the machine, asks the controller, applies the command.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from machine import Machine

import snocp

HERE = Path(__file__).parent


def main(results_dir: str = "results", steps: int = 150) -> list[float]:
    ctrl = snocp.load_controller(HERE / "lift.yaml", mode="structured", results_dir=results_dir)
    errors = []
    for goal in (1.0, -0.5):
        m = Machine(seed=2)
        m.start([0.0, 0.0])
        ctrl.reset(goal=[goal])
        for _ in range(steps):  # 3 s
            m.apply(ctrl(m.read()))
        errors.append(abs(m.x[0] - goal))
        print(
            f"goal {goal:+.2f} rad: theta after {steps * 0.02:.1f} s = {m.x[0]:+.4f} rad, "
            f"speed {m.x[1]:+.4f} rad/s, median step {np.median([r.step_time for r in ctrl.records]) * 1e3:.1f} ms"
        )
    return errors


if __name__ == "__main__":
    errs = main()
    sys.exit(0 if max(errs) < 0.1 else 1)
