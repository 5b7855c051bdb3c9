"""The one markdown row format the scaling benchmarks print: one row per mode of a solve result."""
from __future__ import annotations


def print_mode_rows(lead: list, res: dict, extra: str = "val_loss") -> None:
    """Rows for structured and autodiff after the ``lead`` cells; ``extra`` is the column before
    the ratio: the model's validation loss, or the median IPOPT iterations of the mode."""
    m = res["modes"]
    ratio = m["autodiff"]["step_time_ms"]["median"] / m["structured"]["step_time_ms"]["median"]
    for mode in ("structured", "autodiff"):
        s = m[mode]
        cell = f"{res['model']['val_loss']:.3g}" if extra == "val_loss" else f"{s['ipopt_iterations']['median']:.0f}"
        cells = [*lead, mode, f"{s['success_rate']:.2f}", f"{s['step_time_ms']['median']:.2f}",
                 f"{s['step_time_ms']['p90']:.2f}", f"{s['solver_time_ms']['median']:.2f}", cell, f"{ratio:.2f}"]
        print("| " + " | ".join(str(c) for c in cells) + " |", flush=True)
