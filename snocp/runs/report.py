"""Per-mode metrics, the per-step CSV, metrics.json and the printed table."""

from __future__ import annotations

import csv
import io
from collections import Counter
from pathlib import Path

import numpy as np

from snocp.runs.episode import Episode
from snocp.runs.folders import cache_line, header
from snocp.util.artifacts import write_json, write_text


def _pct(values, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def plan_outcomes(episodes: list[Episode]) -> dict[str, int]:
    """How the episodes' ``ocp.plan`` plans ended (converged, not_converged, failed: ``StepRecord.plan``);
    empty without a plan."""
    return dict(sorted(Counter(r.plan for e in episodes for r in e.records if r.plan is not None).items()))


def mode_metrics(episodes: list[Episode]) -> dict:
    """The figures of one mode over its episodes (times in milliseconds)."""
    recs = [r for e in episodes for r in e.records]
    step_ms = [r.step_time * 1e3 for r in recs]
    solver_ms = [r.solver_time * 1e3 for r in recs if r.solves > 0]
    iters = [r.iterations for r in recs if r.solves > 0]
    errors = [e.final_error for e in episodes]
    out = {
        "episodes": len(episodes),
        "success_rate": float(np.mean([e.success for e in episodes])) if episodes else 0.0,
        "final_error": {"median": _pct(errors, 50), "max": float(np.max(errors)) if errors else float("nan")},
        "closed_loop_cost": {"median": _pct([e.cost for e in episodes], 50)},
        "step_time_ms": {
            "median": _pct(step_ms, 50),
            "p90": _pct(step_ms, 90),
            "p99": _pct(step_ms, 99),
            "mean": float(np.mean(step_ms)) if step_ms else float("nan"),
        },  # compute per step
        "solver_time_ms": {"median": _pct(solver_ms, 50), "p90": _pct(solver_ms, 90), "p99": _pct(solver_ms, 99)},
        "solver_iterations": {"median": _pct(iters, 50), "p90": _pct(iters, 90)},
        "solver_status": dict(sorted(Counter(r.status for r in recs).items())),
        "fallback_steps": int(sum(r.fallback for r in recs)),
        "failed_episodes": int(sum(e.failed for e in episodes)),
        "terminated_episodes": int(sum(e.terminated for e in episodes)),
        "mean_env_return": float(np.mean([e.env_return for e in episodes])) if episodes else float("nan"),
        "steps": len(recs),
    }
    plans = plan_outcomes(episodes)
    if plans:
        out["plans"] = plans  # ocp.plan: how many plans converged within plan.iterations
    return out


def metrics(problem_name: str, model: dict, results: dict[str, list[Episode]]) -> dict:
    """``model``: the checkpoint's samples, train_loss, val_loss, hash and device (``Artifacts.model_info``)."""
    out = {
        "problem": problem_name,
        "model": {
            "samples": int(model["samples"]),
            "train_loss": float(model["train_loss"]),
            "val_loss": float(model["val_loss"]),
            "hash": model.get("hash"),
            "device": model.get("device"),  # where it was trained (train.device); null before the field
        },
        "modes": {m: mode_metrics(eps) for m, eps in results.items()},
    }
    modes = out["modes"]
    if "structured" in modes and len(modes) > 1:
        s, c = modes["structured"], {}
        for name, a in modes.items():
            if name == "structured":
                continue
            c[f"step_time_ratio_{name}_over_structured"] = a["step_time_ms"]["median"] / s["step_time_ms"]["median"]
            c[f"solver_time_ratio_{name}_over_structured"] = (
                a["solver_time_ms"]["median"] / s["solver_time_ms"]["median"]
            )
            c[f"success_rate_difference_structured_minus_{name}"] = s["success_rate"] - a["success_rate"]
        out["comparison"] = c
    return out


def steps_csv(results: dict[str, list[Episode]], state_labels: list[str], control_labels: list[str]) -> str:
    """One row per controller step; the state and control columns are named as the plots name them
    (mode, episode, step, the N states, the M controls, the N goal entries, then the timings)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "mode",
            "episode",
            "step",
            *state_labels,
            *control_labels,
            *[f"goal {s}" for s in state_labels],
            "step_time_ms",
            "solver_time_ms",
            "solver_iterations",
            "status",
            "fallback",
        ]
    )
    for mode, eps in results.items():
        for e in eps:
            for k, r in enumerate(e.records):
                w.writerow(
                    [
                        mode,
                        e.index,
                        k,
                        *[f"{v:.6g}" for v in r.x],
                        *[f"{v:.6g}" for v in r.u],
                        *[f"{v:.6g}" for v in e.goal],
                        f"{r.step_time * 1e3:.4f}",
                        f"{r.solver_time * 1e3:.4f}",
                        r.iterations,
                        r.status,
                        int(r.fallback),
                    ]
                )
    return buf.getvalue()


def aligned(header: list[str], rows: list[list[str]]) -> str:
    """A fixed-width text table: the first column left-aligned, the others right-aligned."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(header), line(["-" * w for w in widths]), *[line(r) for r in rows]])


def table(m: dict) -> str:
    """A short fixed-width table of the per-mode figures, headed by what produced them."""
    cols = [
        ("mode", "{}"),
        ("success", "{:.2f}"),
        ("err med", "{:.3g}"),
        ("err max", "{:.3g}"),
        ("cost med", "{:.4g}"),
        ("step ms med", "{:.2f}"),
        ("step ms p90", "{:.2f}"),
        ("solver ms med", "{:.2f}"),
        ("iters med", "{:.0f}"),
        ("fallbacks", "{}"),
    ]
    rows = []
    for mode, s in m["modes"].items():
        vals = [
            mode,
            s["success_rate"],
            s["final_error"]["median"],
            s["final_error"]["max"],
            s["closed_loop_cost"]["median"],
            s["step_time_ms"]["median"],
            s["step_time_ms"]["p90"],
            s["solver_time_ms"]["median"],
            s["solver_iterations"]["median"],
            s["fallback_steps"],
        ]
        rows.append([fmt.format(v) for (_, fmt), v in zip(cols, vals)])
    out = []
    if "run" in m:
        out.append(f"run: {header(m['run'])}")
        if m["run"].get("cache"):
            out.append(cache_line(m["run"]["cache"]))
    out.append(aligned([c[0] for c in cols], rows))
    if any(s["terminated_episodes"] for s in m["modes"].values()):
        out.append(
            "mean env return: " + ", ".join(f"{mode} {s['mean_env_return']:.2f}" for mode, s in m["modes"].items())
        )
    mdl = m["model"]
    out.append(
        f"model: {mdl['samples']} samples, train loss {mdl['train_loss']:.4g}, validation loss {mdl['val_loss']:.4g}"
    )
    agg = m.get("aggregation", {})
    if "selection_set" in agg:
        out.append(
            f"aggregation: the first model {agg['first_model_success']:.2f} on the selection set of "
            f"{agg['selection_set']['episodes']} episodes (seed {agg['selection_set']['seed']})"
        )
    for rnd in agg.get("rounds", []):
        on_set = ""
        if "selection_set_success" in rnd:
            k = rnd["selected_round"]
            on_set = (
                f"; its model {rnd['selection_set_success']:.2f} on the selection set, selected: "
                f"{'the first model' if k == 0 else f'round {k}'} ({rnd['selected_success']:.2f})"
            )
        out.append(
            f"aggregation round {rnd['round']}: success {rnd['success_rate']:.2f} of {rnd['episodes']} "
            f"noisy episodes, loss on its new data {rnd['loss_on_new_data']:.4g}, {rnd['samples']} samples "
            f"after it, validation loss {rnd['val_loss']:.4g}{on_set}"
        )
    c = m.get("comparison", {})
    for name in m["modes"]:
        if f"step_time_ratio_{name}_over_structured" in c:
            out.append(
                f"{name} / structured: step time x{c[f'step_time_ratio_{name}_over_structured']:.2f}, "
                f"solver time x{c[f'solver_time_ratio_{name}_over_structured']:.2f}"
            )
    return "\n".join(out)


def write(out_dir: Path, m: dict, results: dict[str, list[Episode]], problem) -> list[Path]:
    from snocp.runs.plots import labels_of  # deferred: matplotlib

    xs, us, _ = labels_of(problem)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "metrics.json", m)
    write_text(out_dir / "steps.csv", steps_csv(results, xs, us))
    return [out_dir / "metrics.json", out_dir / "steps.csv"]
