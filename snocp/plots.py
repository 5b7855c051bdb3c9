"""State plots in the spirit of the paper's figure: each state over time, the goal in black."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from snocp.artifacts import atomic_path  # noqa: E402
from snocp.evaluate import Episode  # noqa: E402

from snocp.modes import color as mode_color  # noqa: E402


def labels_of(problem) -> tuple[list[str], list[str], str]:
    """State labels, control labels and the time axis label of a problem's plots and CSV columns:
    ``env.state_labels`` / ``env.control_labels`` of the problem file, else the Plant's."""
    from snocp.plants import Plant

    plant = problem.plant.plant if problem.plant is not None else Plant(id=str(problem.env.id))
    xs, us = plant.labels(problem.nx, problem.nu)
    xs = list(problem.env.state_labels) + xs[len(problem.env.state_labels):]
    us = list(problem.env.control_labels) + us[len(problem.env.control_labels):]
    unit = "env step" if plant.time_unit == "step" else f"time [{plant.time_unit}]"
    return xs, us, unit


def _label(labels: list[str], i: int) -> str:
    return labels[i] if i < len(labels) else f"x{i}"


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def state_plot(episodes: list[Episode], dt: float, labels: list[str], title: str, path: Path,
               time_unit: str = "time [s]") -> None:
    """All episodes of one mode: each state over time, each episode's goal as a black dashed line."""
    nx = episodes[0].X.shape[1]
    fig, axes = plt.subplots(nx, 1, figsize=(7, 1.8 * nx), sharex=True)
    axes = np.atleast_1d(axes)
    cmap = plt.get_cmap("tab10")
    for e in episodes:
        t = np.arange(len(e.X)) * dt
        for i, ax in enumerate(axes):
            ax.plot(t, e.X[:, i], color=cmap(e.index % 10), lw=1.2, alpha=0.9 if e.success else 0.5,
                    ls="-" if e.success else ":")
            ax.plot([t[0], t[-1]], [e.goal[i], e.goal[i]], color="black", lw=0.8, ls="--")
    for i, ax in enumerate(axes):
        ax.set_ylabel(_label(labels, i))
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(time_unit)
    ok = sum(e.success for e in episodes)
    fig.suptitle(f"{title}: {ok}/{len(episodes)} episodes succeed (dotted: failed; black: goal)")
    fig.tight_layout()
    _save(fig, path)


def overlay_plot(by_mode: dict[str, Episode], dt: float, labels: list[str], title: str, path: Path,
                 time_unit: str = "time [s]") -> None:
    """One episode, every mode overlaid, the goal in black."""
    any_ep = next(iter(by_mode.values()))
    nx = any_ep.X.shape[1]
    fig, axes = plt.subplots(nx, 1, figsize=(7, 1.8 * nx), sharex=True)
    axes = np.atleast_1d(axes)
    for mode, e in by_mode.items():
        t = np.arange(len(e.X)) * dt
        for i, ax in enumerate(axes):
            ax.plot(t, e.X[:, i], color=mode_color(mode), lw=1.5, label=f"{mode} ({'ok' if e.success else 'fail'})")
    t_end = max(len(e.X) for e in by_mode.values()) * dt
    for i, ax in enumerate(axes):
        ax.plot([0, t_end], [any_ep.goal[i]] * 2, color="black", lw=1.0, ls="--", label="goal" if i == 0 else None)
        ax.set_ylabel(_label(labels, i))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(time_unit)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def write(out_dir: Path, results: dict[str, list[Episode]], dt: float, labels: list[str], name: str,
          time_unit: str = "time [s]") -> list[Path]:
    paths = []
    for mode, eps in results.items():
        if eps:
            p = out_dir / f"states_{mode}.png"
            state_plot(eps, dt, labels, f"{name} - {mode}", p, time_unit)
            paths.append(p)
    if len(results) > 1 and all(results.values()):
        p = out_dir / "states_overlay.png"
        overlay_plot({m: eps[0] for m, eps in results.items()}, dt, labels, f"{name} - episode 0, all modes", p,
                     time_unit)
        paths.append(p)
    return paths
