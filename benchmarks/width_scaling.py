"""Step time against the hidden width of the subnets, per mode.

For widths {32, 64, 128, 256} (two hidden layers each), trains the arm model (cached per width:
the width is part of the model's hash), runs the first seeded episodes in one process and
prints per mode the success rate, median / p90 step time, median solver time and the ratio
of its step time to structured's.

    python benchmarks/width_scaling.py [--problem problems/arm_reach.yaml] [--episodes 3]
"""

from __future__ import annotations

from dataclasses import replace

try:
    from _table import run_sweep  # run as a script: benchmarks/ is on sys.path
except ImportError:  # pragma: no cover
    from benchmarks._table import run_sweep

WIDTHS = (32, 64, 128, 256)


def with_width(base, w: int):
    return replace(base, name=f"{base.name}_w{w}", model=replace(base.model, hidden=(w, w)))


def main() -> None:
    run_sweep("width_scaling", "width", WIDTHS, with_width, extra="val_loss")


if __name__ == "__main__":
    main()
