"""Step time against the horizon T (the paper's open question on scale), per mode.

For T in {10, 20, 40, 80}, runs the problem's first seeded episodes in one process (the model
is cached: the horizon is not part of its hash) and prints per mode the median and p90 step
time, the median solver time, the success rate, and the ratio of its step time to structured's.

    python benchmarks/horizon_scaling.py [--problem problems/arm_reach.yaml] [--episodes 3] [--values 10,20,40,80]
"""

from __future__ import annotations

from dataclasses import replace

try:
    from _table import run_sweep  # run as a script: benchmarks/ is on sys.path
except ImportError:  # pragma: no cover
    from benchmarks._table import run_sweep

HORIZONS = (10, 20, 40, 80)


def with_horizon(base, T: int):
    return replace(base, name=f"{base.name}_T{T}", ocp=replace(base.ocp, horizon=T))


def main() -> None:
    run_sweep("horizon_scaling", "T", HORIZONS, with_horizon, extra="iterations")


if __name__ == "__main__":
    main()
