"""The analysis' figure, ``jacobians.png``: box plots of the relative error per block, source and
set, and the A-block error against the distance from x_o; or, without a truth, the model-only
figure. Imports matplotlib (half a second), so the orchestrator imports this module when it draws."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from snocp.problem import Problem  # noqa: E402
from snocp.runs.analysis.metrics import BLOCKS, SOURCES  # noqa: E402
from snocp.util.artifacts import atomic_path  # noqa: E402

COLORS = {
    "structured": "tab:red",
    "autodiff": "tab:blue",
    "plant_step": "tab:gray",
    "structured_vs_secant": "tab:orange",
}
MARKERS = {"random": "o", "data": "s", "closed_loop": "^", "closed_loop_autodiff": "v"}
SET_LABELS = {
    "random": "random",
    "data": "data",
    "closed_loop": "closed loop\n(structured)",
    "closed_loop_autodiff": "closed loop\n(autodiff)",
}
BOX_LABELS = {
    "structured": "structured A, B vs true",
    "autodiff": "autodiff vs true",
    "plant_step": "plant one-step quotient vs true (floor)",
    "structured_vs_secant": "structured A vs secant",
}


def _save(fig, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _error_panel(ax, block: str, computed: dict) -> None:
    """The ``block``'s relative errors: a group of boxes per set, one box per comparison."""
    # B_sec is the true B (control-affine plants), so the B panel has no secant box
    names = (*SOURCES, "plant_step", *(("structured_vs_secant",) if block == "A" else ()))
    pos, data, colors, ticks = [], [], [], []
    for i, (set_name, c) in enumerate(computed.items()):
        base = i * (len(names) + 1)
        ticks.append((base + (len(names) - 1) / 2, f"{SET_LABELS.get(set_name, set_name)}\nn={len(c['x'])}"))
        for j, n in enumerate(names):
            v = c["rel"][n][block]
            v = v[np.isfinite(v) & (v > 0)]
            pos.append(base + j)
            data.append(v if len(v) else np.array([np.nan]))
            colors.append(COLORS[n])
    if data:
        bp = ax.boxplot(data, positions=pos, widths=0.8, whis=(10, 90), showfliers=False, patch_artist=True)
        for patch, col in zip(bp["boxes"], colors):
            patch.set_facecolor(col)
            patch.set_alpha(0.6)
        for med in bp["medians"]:
            med.set_color("black")
    ax.set_yscale("log")
    ax.set_xticks([t[0] for t in ticks], [t[1] for t in ticks], fontsize=8)
    ax.set_ylabel("relative error ||J - J_ref||_F / ||J_ref||_F")
    ax.set_title(f"{block}-block (df/d{'x' if block == 'A' else 'u'}); box p25-p75, whiskers p10-p90", fontsize=10)
    ax.grid(alpha=0.3, axis="y")


def _distance_panel(ax, computed: dict) -> None:
    """The A-block errors of structured and autodiff against the distance from x_o, a marker per set."""
    for set_name, c in computed.items():
        for n in ("structured", "autodiff"):
            ax.scatter(c["distance"], c["rel"][n]["A"], s=9, alpha=0.45, color=COLORS[n], marker=MARKERS[set_name])
    handles = [
        Line2D([], [], ls="", marker="o", color=COLORS[n], label=f"{n} A vs true") for n in ("structured", "autodiff")
    ]
    handles += [
        Line2D([], [], ls="", marker=MARKERS[s], color="black", label=SET_LABELS.get(s, s).replace("\n", " "))
        for s in computed
    ]
    ax.legend(handles=handles, fontsize=8, loc="best")
    ax.set_yscale("log")
    ax.set_xlabel("distance from x_o, ||(x - x_o) / sigma||  (sigma: dataset std per entry)")
    ax.set_ylabel("A-block relative error")
    ax.set_title("A-block error vs distance from x_o", fontsize=10)
    ax.grid(alpha=0.3)


def plot(computed: dict, problem: Problem, path: str | Path) -> None:
    """Box plots of the relative error per block x source x set, and A-block error vs distance from x_o."""
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.2), gridspec_kw={"width_ratios": [1.15, 1, 1]})
    for ax, block in zip(axes[:2], BLOCKS):
        _error_panel(ax, block, computed)
    axes[0].legend(
        [plt.Rectangle((0, 0), 1, 1, color=COLORS[n], alpha=0.6) for n in BOX_LABELS],
        BOX_LABELS.values(),
        fontsize=8,
        loc="best",
    )
    _distance_panel(axes[2], computed)
    fig.suptitle(
        f"{problem.name}: learned A, B and the network's autodiff Jacobian vs the plant's Jacobian "
        f"(x_o = {[round(v, 3) for v in (problem.model.state_offset or [0.0] * problem.nx)]})"
    )
    fig.tight_layout()
    _save(fig, path)


def plot_model_only(computed: dict, problem: Problem, path: Path) -> None:
    """The model against data only: the one-step prediction error per set, and the learned A, B
    against the model's own Jacobian per set and block."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    names = list(computed)
    panels = (
        (
            axes[0],
            "one-step prediction ||f - xdot|| / rms||xdot||",
            [computed[n]["prediction"] for n in names],
            [SET_LABELS.get(n, n) for n in names],
        ),
        (
            axes[1],
            "learned A, B vs the model's own Jacobian (relative Frobenius)",
            [computed[n]["rel"][b] for n in names for b in BLOCKS],
            [f"{SET_LABELS.get(n, n)}\n{b}" for n in names for b in BLOCKS],
        ),
    )
    for ax, title, data, labels in panels:
        data = [v[np.isfinite(v) & (v > 0)] for v in data]
        data = [v if len(v) else np.array([np.nan]) for v in data]
        if data:
            ax.boxplot(data, whis=(10, 90), showfliers=False)
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(
        f"{problem.name}: the model against data only (no true dynamics or state setter for "
        f"{problem.env.id or 'a plant'}); box p25-p75, whiskers p10-p90",
        fontsize=10,
    )
    fig.tight_layout()
    _save(fig, path)
