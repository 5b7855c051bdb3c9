"""State and control plots that draw what success means.

Every figure has one panel per state and, below them, one panel per control input with the
control bounds (``ocp.u_lower`` / ``ocp.u_upper``) as thin grey lines. On the state panels:

- ``final_state`` / ``hold``: the goal and the tolerance band (goal +- tolerance, shaded) for each
  entry whose tolerance is finite. An entry with an infinite tolerance (unchecked) gets no
  line when ``ocp.Q`` and ``ocp.Q_terminal`` of it are both zero, else a thin dotted "cost
  target" (the cost pulls towards it, success does not check it).
- ``terminated``: success is the env's own termination. A criterion the env exposes (see
  :func:`success_lines`: the flag of gymnasium's mountain car) is drawn as its own line, in
  place of the goal; other weighted entries of ``task.goal_indices`` (all, if empty) are drawn
  as a "target" at the goal.
- Angles (``task.angle_indices``) succeed modulo 2 pi, so their goal is also drawn at each
  goal + 2 pi k the data reaches.

In the per-mode plots each episode's goal is dashed in the episode's colour; a goal that is the
same for every episode is drawn once, dashed dark grey. Legends sit below the axes, outside
the data. The figures are built by ``_state_figure`` / ``_overlay_figure`` (returned, for tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from snocp.plants.plant import Plant  # noqa: E402
from snocp.problem.modes import color as mode_color  # noqa: E402
from snocp.runs.episode import Episode  # noqa: E402
from snocp.util.artifacts import atomic_path  # noqa: E402

Criteria = dict[int, tuple[float, str]]

SHARED = "0.25"  # a goal common to every episode (dark grey)
CRITERION = "black"  # a success criterion of the env (the mountain car's flag)
BOUND = "0.55"  # control and state bounds
XBOUND_STYLE = (0, (1, 3))  # state bounds: sparse dots


def labels_of(problem) -> tuple[list[str], list[str], str]:
    """State labels, control labels and the time axis label of a problem's plots and CSV columns:
    ``env.state_labels`` / ``env.control_labels`` of the problem file, else the Plant's."""
    plant = problem.plant.plant if problem.plant is not None else Plant(id=str(problem.env.id))
    xs, us = plant.labels(problem.nx, problem.nu)
    xs = list(problem.env.state_labels) + xs[len(problem.env.state_labels) :]
    us = list(problem.env.control_labels) + us[len(problem.env.control_labels) :]
    unit = "env step" if plant.time_unit == "step" else f"time [{plant.time_unit}]"
    return xs, us, unit


def success_lines(problem) -> Criteria:
    """Success criteria the plant states itself (``Plant.success_marks``), as {state index: (value,
    label)}, for a ``terminated`` problem: the mountain car's flag; else ``{}``."""
    if problem.evaluation.success.kind != "terminated" or problem.plant is None:
        return {}
    return {int(i): (float(v), str(label)) for i, v, label in problem.plant.plant.success_marks}


# --------------------------------------------------------------------------------- what to draw
@dataclass(frozen=True)
class Mark:
    """What a state panel shows of success: ``band`` (goal +- tolerance), ``target`` (the goal of
    a ``terminated`` problem), ``cost`` (an unchecked but weighted goal), ``criterion`` (a
    line at ``value`` with ``label``, not the goal)."""

    kind: str
    tolerance: float = 0.0
    value: float = math.nan
    label: str = ""


def goal_marks(problem, criteria: Criteria | None = None) -> list[Mark | None]:
    """One :class:`Mark` (or None: nothing to draw) per state of ``problem``."""
    criteria = criteria or {}
    sc = problem.evaluation.success
    o = problem.ocp
    nx = problem.nx
    terminal = o.Q if isinstance(o.Q_terminal, str) else o.Q_terminal  # lqr: P weights what Q weights
    weighted = [o.Q[i] > 0 or terminal[i] > 0 for i in range(nx)]
    goal_idx = set(problem.task.goal_indices) or set(range(nx))
    marks: list[Mark | None] = []
    for i in range(nx):
        if i in criteria:
            value, label = criteria[i]
            marks.append(Mark("criterion", value=float(value), label=str(label)))
        elif sc.kind == "terminated":
            marks.append(None if not weighted[i] else Mark("target" if i in goal_idx else "cost"))
        else:
            tol = sc.tolerance[i] if i < len(sc.tolerance) else math.inf
            if math.isfinite(tol):
                marks.append(Mark("band", tolerance=float(tol)))
            else:
                marks.append(Mark("cost") if weighted[i] else None)
    return marks


def criterion_text(problem, criteria: Criteria | None = None) -> str:
    """One line saying what success means, for the figure title."""
    sc = problem.evaluation.success
    xs, _, _ = labels_of(problem)
    if sc.kind == "terminated":
        lines = [f"{_label(xs, i)} reaches {v:g}" for i, (v, _) in sorted((criteria or {}).items())]
        return "success = the env's own termination" + (f": {'; '.join(lines)}" if lines else "")
    tol = sc.tolerance
    unchecked = [xs[i] for i in range(problem.nx) if i < len(tol) and not math.isfinite(tol[i])]
    when = "at the final step" if sc.kind == "final_state" else f"for the last {sc.hold_time:g} s"
    text = f"success = every checked state inside its band {when}"
    return text + (f" (unchecked: {', '.join(unchecked)})" if unchecked else "")


# --------------------------------------------------------------------------------- drawing
def _label(labels: list[str], i: int) -> str:
    return labels[i] if i < len(labels) else f"x{i}"


def _centres(problem, i: int, goal: float, lo: float, hi: float, width: float) -> list[float]:
    """The goal, and for an angle each goal + 2 pi k within the data range [lo, hi] (+- width)."""
    if i not in problem.task.angle_indices or not (math.isfinite(lo) and math.isfinite(hi)):
        return [goal]
    two_pi = 2 * math.pi
    k_lo = math.ceil((lo - width - goal) / two_pi)
    k_hi = math.floor((hi + width - goal) / two_pi)
    return sorted({goal} | {goal + k * two_pi for k in range(k_lo, k_hi + 1)})


def _draw_mark(ax, mark: Mark, problem, i: int, goal: float, color, t0: float, t1: float, lo: float, hi: float) -> None:
    if mark.kind == "criterion":
        ax.axhline(mark.value, color=CRITERION, lw=1.4, ls="-.", gid="criterion", zorder=1)
        return
    width = mark.tolerance if mark.kind == "band" else 0.0
    for c in _centres(problem, i, goal, lo, hi, width):
        if mark.kind == "band":
            ax.fill_between(
                [t0, t1], [c - width] * 2, [c + width] * 2, color=color, alpha=0.13, lw=0, gid="band", zorder=0
            )
        if mark.kind == "cost":
            ax.plot([t0, t1], [c, c], color=color, lw=0.8, ls=":", gid="cost_target", zorder=1)
        else:
            ax.plot([t0, t1], [c, c], color=color, lw=1.1, ls="--", gid="goal", zorder=1)


def _layout(problem, n_panels: int):
    fig, axes = plt.subplots(n_panels, 1, figsize=(8, 1.55 * n_panels + 1.6), sharex=True, layout="constrained")
    return fig, list(np.atleast_1d(axes))


def _controls(axes_u: list, problem, us: list[str]) -> None:
    o = problem.ocp
    for j, ax in enumerate(axes_u):
        for b in (o.u_lower[j], o.u_upper[j]):
            if math.isfinite(b):
                ax.axhline(b, color=BOUND, lw=0.7, gid="u_bound", zorder=0)
        ax.set_ylabel(_label(us, j))


def _state_bounds(axes_x: list, problem) -> bool:
    """The OCP's state box as thin grey lines, where it lies inside the data's view (so a box far
    from the trajectories does not squash them)."""
    o = problem.ocp
    drawn = False
    for i, ax in enumerate(axes_x):
        lo, hi = ax.get_ylim()
        for b in (o.x_lower[i], o.x_upper[i]):
            if math.isfinite(b) and lo <= b <= hi:
                ax.axhline(b, color=BOUND, lw=0.7, ls=XBOUND_STYLE, gid="x_bound", zorder=0)
                drawn = True
        ax.set_ylim(lo, hi)
    return drawn


def _control_trace(ax, t: np.ndarray, u: np.ndarray, **kw) -> None:
    if len(u):
        ax.step(t[: len(u) + 1], np.append(u, u[-1]), where="post", **kw)


def _data_range(episodes, i: int) -> tuple[float, float]:
    vals = np.concatenate([e.X[:, i] for e in episodes])
    vals = vals[np.isfinite(vals)]
    return (float(vals.min()), float(vals.max())) if len(vals) else (math.nan, math.nan)


def _hold_window(axes_x: list, problem, t_end: float) -> bool:
    sc = problem.evaluation.success
    if sc.kind != "hold" or sc.hold_time <= 0:
        return False
    for ax in axes_x:
        ax.axvspan(max(0.0, t_end - sc.hold_time), t_end, color="gold", alpha=0.12, lw=0, gid="hold_window", zorder=0)
    return True


def _mark_handles(marks: list[Mark | None], goals: list[tuple[str, str]], held: bool, x_bounds: bool) -> list:
    """Legend entries of what was drawn; ``goals``: (colour, text) of each kind of goal line."""
    kinds = {m.kind for m in marks if m is not None}
    h = []
    if "band" in kinds:
        h += [Line2D([], [], color=c, lw=1.1, ls="--", label=text) for c, text in goals]
        h.append(Patch(color="0.4", alpha=0.25, lw=0, label="success tolerance (goal +- tol)"))
    if "target" in kinds:
        h += [
            Line2D(
                [], [], color=c, lw=1.1, ls="--", label=text.replace("goal", "target") + ", success = env termination"
            )
            for c, text in goals
        ]
    if "cost" in kinds:
        h.append(Line2D([], [], color=SHARED, lw=0.8, ls=":", label="cost target (not checked for success)"))
    for m in marks:
        if m is not None and m.kind == "criterion":
            h.append(Line2D([], [], color=CRITERION, lw=1.4, ls="-.", label=m.label))
    if held:
        h.append(Patch(color="gold", alpha=0.3, lw=0, label="hold window"))
    h.append(Line2D([], [], color=BOUND, lw=0.7, label="control bounds"))
    if x_bounds:
        h.append(Line2D([], [], color=BOUND, lw=0.7, ls=XBOUND_STYLE, label="state bounds (OCP)"))
    return h


def _finish(fig, axes_x, axes_u, problem, handles: list, title: str, time_label: str) -> None:
    xs, _, _ = labels_of(problem)
    for i, ax in enumerate(axes_x):
        ax.set_ylabel(_label(xs, i))
    for ax in axes_x + axes_u:
        ax.grid(alpha=0.3)
    axes_u_or_x = axes_u or axes_x
    axes_u_or_x[-1].set_xlabel(time_label)
    fig.suptitle(title, fontsize=10)
    fig.legend(handles=handles, loc="outside lower center", ncol=min(3, len(handles)), fontsize=8, frameon=False)


def _episode_colour(e: Episode, n: int):
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return cmap(e.index % cmap.N)


def _state_figure(episodes: list[Episode], problem, title: str, criteria: Criteria | None = None):
    """The figure of :func:`state_plot` (not saved)."""
    if criteria is None:
        criteria = success_lines(problem)
    xs, us, time_label = labels_of(problem)
    nx, nu = episodes[0].X.shape[1], problem.nu
    fig, axes = _layout(problem, nx + nu)
    axes_x, axes_u = axes[:nx], axes[nx:]
    dt = float(problem.env.dt or 1.0)
    n = max(e.index for e in episodes) + 1
    t_end = max(len(e.X) - 1 for e in episodes) * dt
    for e in episodes:
        t = np.arange(len(e.X)) * dt
        kw = dict(
            color=_episode_colour(e, n), lw=1.2, alpha=0.9 if e.success else 0.6, ls="-" if e.success else ":", zorder=2
        )
        for i, ax in enumerate(axes_x):
            ax.plot(t, e.X[:, i], gid="state", **kw)
        U = np.asarray(e.U, float).reshape(len(e.U), -1) if len(e.U) else np.zeros((0, nu))
        for j, ax in enumerate(axes_u):
            _control_trace(ax, t, U[:, j], gid="control", **kw)
    marks = goal_marks(problem, criteria)
    shared, distinct = False, False
    for i, (ax, mark) in enumerate(zip(axes_x, marks)):
        if mark is None:
            continue
        lo, hi = _data_range(episodes, i)
        goals = [float(e.goal[i]) for e in episodes]
        if mark.kind == "criterion" or np.allclose(goals, goals[0]):
            shared |= mark.kind != "criterion"
            _draw_mark(ax, mark, problem, i, goals[0], SHARED, 0.0, t_end, lo, hi)
        else:
            distinct = True
            for e, g in zip(episodes, goals):
                _draw_mark(ax, mark, problem, i, g, _episode_colour(e, n), 0.0, t_end, lo, hi)
    x_bounds = _state_bounds(axes_x, problem)
    _controls(axes_u, problem, us)
    held = _hold_window(axes_x, problem, t_end)
    handles = [Line2D([], [], color="0.4", lw=1.2, label="succeeded (colour: episode)")]
    if not all(e.success for e in episodes):
        handles.append(Line2D([], [], color="0.4", lw=1.2, ls=":", label="failed"))
    goal_kinds = ([("0.4", "goal (episode's colour)")] if distinct else []) + (
        [(SHARED, "goal (all episodes)")] if shared else []
    )
    handles += _mark_handles(marks, goal_kinds, held, x_bounds)
    ok = sum(e.success for e in episodes)
    _finish(
        fig,
        axes_x,
        axes_u,
        problem,
        handles,
        f"{title}: {ok}/{len(episodes)} episodes succeed\n{criterion_text(problem, criteria)}",
        time_label,
    )
    return fig


def _overlay_figure(by_mode: dict[str, Episode], problem, title: str, criteria: Criteria | None = None):
    """The figure of :func:`overlay_plot` (not saved)."""
    if criteria is None:
        criteria = success_lines(problem)
    xs, us, time_label = labels_of(problem)
    eps = list(by_mode.values())
    nx, nu = eps[0].X.shape[1], problem.nu
    fig, axes = _layout(problem, nx + nu)
    axes_x, axes_u = axes[:nx], axes[nx:]
    dt = float(problem.env.dt or 1.0)
    t_end = max(len(e.X) - 1 for e in eps) * dt
    handles = []
    for k, (mode, e) in enumerate(by_mode.items()):
        c = mode_color(mode) or f"C{k}"
        t = np.arange(len(e.X)) * dt
        kw = dict(color=c, lw=1.5, alpha=0.9, ls="-" if e.success else ":", zorder=2)
        for i, ax in enumerate(axes_x):
            ax.plot(t, e.X[:, i], gid="state", **kw)
        U = np.asarray(e.U, float).reshape(len(e.U), -1) if len(e.U) else np.zeros((0, nu))
        for j, ax in enumerate(axes_u):
            _control_trace(ax, t, U[:, j], gid="control", **kw)
        handles.append(Line2D([], [], label=f"{mode} ({'ok' if e.success else 'fail'})", **kw))
    marks = goal_marks(problem, criteria)
    for i, (ax, mark) in enumerate(zip(axes_x, marks)):
        if mark is not None:
            lo, hi = _data_range(eps, i)
            _draw_mark(ax, mark, problem, i, float(eps[0].goal[i]), SHARED, 0.0, t_end, lo, hi)
    x_bounds = _state_bounds(axes_x, problem)
    _controls(axes_u, problem, us)
    held = _hold_window(axes_x, problem, t_end)
    handles += _mark_handles(marks, [(SHARED, "goal")], held, x_bounds)
    _finish(fig, axes_x, axes_u, problem, handles, f"{title}\n{criterion_text(problem, criteria)}", time_label)
    return fig


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------------- the API
def state_plot(episodes: list[Episode], problem, title: str, path: Path, criteria: Criteria | None = None) -> None:
    """All episodes of one mode: the states with what success means (see the module docstring),
    the controls and their bounds below. ``criteria`` ({state index: (value, label)}) replaces
    the goal of those states; None: :func:`success_lines` of the problem."""
    _save(_state_figure(episodes, problem, title, criteria), Path(path))


def overlay_plot(
    by_mode: dict[str, Episode], problem, title: str, path: Path, criteria: Criteria | None = None
) -> None:
    """One episode, every mode overlaid in its colour (``snocp.problem.modes.color``), the same panels."""
    _save(_overlay_figure(by_mode, problem, title, criteria), Path(path))


def figures(results: dict[str, list[Episode]], problem) -> list[tuple]:
    """What ``write`` draws: (file name, figure builder, its arguments) for ``states_<mode>.png``
    per mode and, with several modes, ``states_overlay.png``."""
    criteria = success_lines(problem)
    out = [
        (f"states_{mode}.png", _state_figure, (eps, problem, f"{problem.name} - {mode}", criteria))
        for mode, eps in results.items()
        if eps
    ]
    if len(results) > 1 and all(results.values()):
        out.append(
            (
                "states_overlay.png",
                _overlay_figure,
                (
                    {m: eps[0] for m, eps in results.items()},
                    problem,
                    f"{problem.name} - episode 0, all modes",
                    criteria,
                ),
            )
        )
    return out


def render(spec: tuple) -> bytes:
    """One of ``figures``' entries drawn to PNG bytes (in any process: the workers draw some)."""
    import io

    _, build, args = spec
    fig = build(*args)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    return buf.getvalue()


def write(out_dir: Path, results: dict[str, list[Episode]], problem, render_all=None) -> list[Path]:
    """``states_<mode>.png`` per mode and, with several modes, ``states_overlay.png``.
    ``render_all`` (a list of ``figures`` entries -> their PNG bytes, e.g.
    ``snocp.runs.workers.Workers.render``) draws them elsewhere; default: here, one after another."""
    specs = figures(results, problem)
    pngs = render_all(specs) if render_all is not None else [render(s) for s in specs]
    paths = []
    for (name, _, _), png in zip(specs, pngs):
        with atomic_path(Path(out_dir) / name) as tmp:
            tmp.write_bytes(png)
        paths.append(Path(out_dir) / name)
    return paths


def aggregation_plot(rounds: list[dict], path: Path, title: str = "", selection: dict | None = None) -> None:
    """Data aggregation (``data.aggregation``, snocp.runs.aggregate), one point per round: the success
    of the round's noisy closed-loop episodes and the loss of the model that drove them on their
    transitions (before training on them), against the round and against the samples that model
    was trained on. The validation loss after the round's retraining is drawn beside the loss.
    With ``selection`` of ``select: best`` the last model's measurement is the point after the
    last round, and the selected model's episodes are ringed; of ``select: monotone``, each
    model's success on the selection set (round 0: the first model) and the selected model's are
    drawn against the round."""
    monotone = bool(selection) and selection.get("select") == "monotone"
    best = bool(selection) and not monotone
    points = rounds + ([selection["measure"]] if best else [])  # the last model's episodes: round R + 1's
    r = [m["round"] for m in points]
    samples = [m["samples_before"] for m in points]
    success = [m["success_rate"] for m in points]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharey="row")
    for col, (xs, xlabel) in enumerate(((r, "round"), (samples, "samples the driving model was trained on"))):
        axes[0, col].plot(xs, success, "o-", color="C0", label="the round's noisy episodes")
        if monotone and col == 0:
            models = [0] + r
            on_set = [selection["first_model_success"]] + [m["selection_set_success"] for m in rounds]
            chosen = [selection["first_model_success"]] + [m["selected_success"] for m in rounds]
            axes[0, 0].plot(models, on_set, "s:", color="C2", label="the round's model, on the selection set")
            axes[0, 0].step(models, chosen, where="post", color="C3", label="the selected model, on the selection set")
            axes[0, 0].legend(loc="best", fontsize=8)
        if best:
            k = selection["selected_round"]  # model k drove round k + 1's episodes
            axes[0, col].plot(
                [xs[k]],
                [success[k]],
                "o",
                ms=14,
                mfc="none",
                color="C3",
                label=f"selected: {'the first model' if k == 0 else f'round {k} model'}",
            )
            axes[0, col].legend(loc="best", fontsize=8)
        axes[0, col].set_ylim(-0.05, 1.05)
        axes[1, col].semilogy(
            xs,
            [m["loss_on_new_data"] for m in points],
            "o-",
            color="C1",
            label="on the round's new data, before retraining",
        )
        axes[1, col].semilogy(
            xs, [m["val_loss_before"] for m in points], "s--", color="0.5", label="validation loss of that model"
        )
        axes[1, col].set_xlabel(xlabel)
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
            ax.xaxis.set_major_locator(MaxNLocator(nbins=6, integer=True))
    axes[0, 0].set_ylabel("success of the round's episodes")
    axes[1, 0].set_ylabel("loss (normalised units)")
    axes[1, 0].legend(loc="best", fontsize=8)
    fig.suptitle(f"{title} - data aggregation" if title else "data aggregation")
    fig.tight_layout()
    _save(fig, Path(path))
