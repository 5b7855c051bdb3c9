"""Do the learned A, B approximate the plant's Jacobians df/dx, df/du?

The structured model is xdot = A(x, u) (x - x_o) + B(x, u) u, and the structured MPC uses A and
B as the constraint Jacobians. Nothing in training asks A to be df/dx: the loss only sees the
product A (x - x_o) + B u. The analysis measures how far apart they are, at three sets of states:

- ``random``: states uniform in the OCP's state box (where a bound is infinite, the dataset's
  1st-99th percentile) and controls uniform in its control box;
- ``data``: samples of the training set (the distribution the model was fitted on);
- ``closed_loop``: the states and controls the ``structured`` controller visited, read from
  ``<results>/<problem>/steps.csv`` as written by ``snocp solve`` (skipped if absent); and, for
  contrast, ``closed_loop_autodiff``: those the ``autodiff`` controller visited, if present.

The truth comes from the plant's spec (:class:`snocp.Plant`), for any plant:

- with true dynamics (``Plant.vector_field``): :func:`~snocp.runs.analysis.truth.true_jacobians`
  is ``casadi.jacobian`` of the continuous-time vector field
  (:func:`snocp.control.factory.true_dynamics` with ``dt`` None), and the ``plant_step`` reference
  is ``casadi.jacobian`` of the plant's one-step map over ``env.dt`` as the quotient
  (x_next - x) / dt (``true_dynamics(problem, dt)``: the plant's own integrator and substeps; the
  mountain car's discrete map without its clipping);
- without true dynamics but with a state setter (``Plant.state_setter``): ``plant_step`` is
  central finite differences of one step of the simulator itself (reset to x through the
  state-setter protocol, one step with u, the state read back), and it is also the truth: the
  result's ``truth`` field and the printed table say so;
- with neither (a bare gymnasium env, or a model learned from a log with no plant): there is no
  truth to compare Jacobians with, and :func:`analyze` checks the model against data alone
  (:func:`analyze_model_only`): its one-step prediction on the training data and on the
  transitions of the latest ``snocp solve`` run, and A, B against the model's own Jacobian (how
  much the structured mode will lean on its exact-tangent fallback); the table says what is
  not checked and what to register for it.

For each set it compares, per block (A-block = df/dx, B-block = df/du), these derivatives with
the truth:

- ``structured``: A and B from ``AB.casadi`` (what the structured MPC uses);
- ``autodiff``: CasADi's exact Jacobian of the same network (``dynamics_autodiff.casadi``),
  which adds dA/dx (x - x_o) + dB/dx u to A and dA/du (x - x_o) + dB/du u to B;
- ``plant_step`` (a reference, not a model): the Jacobian of the plant's own one-step
  difference quotient (x_next - x) / dt. The model is trained on that quotient, so even a
  perfect fit differs from the continuous-time Jacobian by this much (an O(dt) discretisation
  floor; zero by construction where the finite-difference plant step is the truth);
- ``autodiff_vs_plant_step``: the autodiff Jacobian against ``plant_step`` (how well the
  network's derivative matches the derivative of what it was fitted to);
- ``structured_vs_secant``: A and B against the plant's *secant* split through x_o rather than
  its tangent. For a control-affine plant, f = f0(x) + G(x) u (all of snocp's own plants), the
  natural split is A_sec = int_0^1 df0/dx(x_o + s (x - x_o)) ds (the secant of the drift) with
  B_sec = G(x), which satisfies A_sec (x - x_o) + B_sec u = f(x, u) - f(x_o, 0) exactly. A
  fitted A can only be the tangent at x_o (and u = 0); away from it, fitting f pulls it towards
  a secant (for gravity, sin(t) = (sin(t) / t) t). The split is not unique (only the product
  A (x - x_o) is fitted), so this is a hint, not a target. B_sec is the true B, so that row
  repeats ``structured`` for the B-block.

Per block: the relative Frobenius error ||J - J_ref||_F / ||J_ref||_F, the cosine similarity
<vec J, vec J_ref> / (||J|| ||J_ref||) and the absolute error ||J - J_ref||_F, as median, p10
and p90 over the states. The one-step prediction error of the model against the plant's
(x_next - x) / dt (as ``plant_step`` computes it) is reported for context, and on the ``data``
set the largest difference between that quotient and the dataset's xdot ("replay": how well the
plant step reproduces the training target). The distance of each state from x_o (normalised per
state entry by the dataset's standard deviation) is related to the A-block error by binned
medians and a Spearman rank correlation.

:func:`analyze` writes ``<results>/<problem>/jacobians.json`` and ``jacobians.png``;
:func:`snocp.runs.analysis.tables.table` formats the result for printing. The modules of
``snocp.runs.analysis``, each importing only those before it: ``batch`` (CasADi at S points),
``truth``, ``metrics``, ``comparison``, ``sets``, ``verdict``, ``tables``, ``plots`` (matplotlib,
imported when drawing) and this orchestrator.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from snocp.data import dataset as dataset_mod
from snocp.problem import Problem
from snocp.runs import folders as runs
from snocp.runs.analysis.comparison import compare, model_derivatives, summarize
from snocp.runs.analysis.metrics import BLOCKS, rel_error, stats
from snocp.runs.analysis.sets import model_only_sets, truth_sets
from snocp.runs.analysis.truth import Truth, missing_truth
from snocp.runs.pipeline import build
from snocp.util.artifacts import write_json


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(f"analyze: {msg}", file=sys.stderr, flush=True)


def analyze(
    problem: Problem, results_dir: str | Path = "results", samples: int = 200, seed: int = 0, progress: bool = True
) -> dict:
    """Compare the learned A, B (and the network's autodiff Jacobian) with the plant's Jacobians.

    Builds or loads the model with :func:`snocp.runs.pipeline.build`, evaluates the ``random``,
    ``data`` and (if the latest solve run's ``steps.csv`` exists) ``closed_loop`` state sets,
    writes ``jacobians.json`` and ``jacobians.png`` into a new run folder
    (``<results_dir>/<problem.name>/latest-analyze``), and returns the dict.
    """
    if samples < 1:
        raise ValueError(f"samples: expected a positive integer, got {samples}")
    results_dir = Path(results_dir)
    why = missing_truth(problem)
    if why is not None:  # no truth: the model against its data only
        art = build(problem, results_dir, progress=progress)
        return analyze_model_only(problem, results_dir, art, samples, seed, progress, why)
    art = build(problem, results_dir, progress=progress)
    truth = Truth(problem)
    try:
        return _analyze(problem, results_dir, art, truth, samples, seed, progress)
    finally:
        truth.close()


def _analyze(problem: Problem, results_dir: Path, art, truth: Truth, samples: int, seed: int, progress: bool) -> dict:
    dataset = dataset_mod.load(art.data_path)
    xo = np.array(problem.model.state_offset if problem.model.state_offset is not None else [0.0] * problem.nx)
    scale = dataset.x.std(axis=0)
    f_o = truth.field(xo[None], np.zeros((1, problem.nu)))[0]
    typical = float(np.median(np.linalg.norm(dataset.xdot, axis=1)))
    secant_ok = bool(np.linalg.norm(f_o) <= 1e-6 * max(typical, 1e-12))
    sets, idx = truth_sets(problem, results_dir, art.checkpoint, dataset, samples, seed)

    out = {
        "problem": problem.name,
        "env": problem.env.id,
        "model_hash": art.checkpoint.get("hash"),
        "state_offset": [float(v) for v in xo],
        "samples": samples,
        "seed": seed,
        "truth": truth.description,
        "distance": "||(x - x_o) / sigma||, sigma the dataset's per-entry standard deviation",
        "distance_scale": [float(v) for v in scale],
        "secant": {
            "valid": secant_ok,
            "f_at_offset": [float(v) for v in f_o],
            "note": "A_sec = int_0^1 df/dx(x_o + s (x - x_o), 0) ds, B_sec = df/du(x, u); an exact "
            "A (x - x_o) + B u split of a control-affine f only if f(x_o, 0) = 0",
        },
        "sets": {},
    }
    computed = {}
    for name, (x, u, notes) in sets.items():
        if x is None:
            out["sets"][name] = {"skipped": True, "notes": notes}
            _log(f"{name}: {notes[0]}", progress)
            continue
        _log(f"{name}: {len(x)} states", progress)
        c = compare(problem, art.export_dir, x, u, xo, scale, truth)
        computed[name] = c
        out["sets"][name] = {"skipped": False, "notes": notes, **summarize(c)}
        if name == "data":
            replay = np.abs(c["xdot"] - dataset.xdot[idx])
            out["sets"][name]["replay_max_abs_error"] = float(replay.max())
            err = np.linalg.norm(c["f"] - dataset.xdot[idx], axis=1)
            out["sets"][name]["prediction"]["rmse_vs_dataset_xdot"] = float(np.sqrt(np.mean(err**2)))
    from snocp.runs.analysis.plots import plot  # deferred: matplotlib

    return _write(problem, results_dir, out, computed, plot, samples, seed, progress)


def _write(
    problem: Problem, results_dir: Path, out: dict, computed: dict, plotter, samples: int, seed: int, progress: bool
) -> dict:
    """jacobians.json and jacobians.png into a new analyze run folder; ``out`` gains their paths."""
    out["run"] = runs.describe(problem, "analyze", {"samples": samples, "seed": seed})
    with runs.new_run(results_dir, problem.name, "analyze") as out_dir:
        final = runs.final_path(out_dir)
        out["json"] = str(final / "jacobians.json")
        out["plot"] = str(final / "jacobians.png")
        write_json(out_dir / "jacobians.json", _finite_json(out))
        plotter(computed, problem, out_dir / "jacobians.png")
    _log(f"wrote {out['json']} and {out['plot']}", progress)
    return out


def _model_only_set(model: dict, xdot: np.ndarray, notes: list) -> tuple[dict, dict]:
    """(the per-sample arrays to plot, the summary for jacobians.json) of one set without a truth:
    the one-step prediction of ``model`` (:func:`model_derivatives`) against ``xdot``, and the
    structured A, B against the autodiff Jacobian."""
    err = np.linalg.norm(model["f"] - xdot, axis=1)
    rms = float(np.sqrt(np.mean(np.sum(xdot**2, axis=1))))
    rel_pred = err / rms if rms > 0 else np.full(len(err), np.nan)
    rel = {b: rel_error(S, J) for b, S, J in zip(BLOCKS, model["structured"], model["autodiff"])}
    summary = {
        "skipped": False,
        "notes": notes,
        "count": int(len(xdot)),
        "prediction": {
            "rel_error": stats(rel_pred),
            "rmse": float(np.sqrt(np.mean(err**2))),
            "rms_xdot": rms,
            "truth": "the plant's one-step quotient (x_next - x) / dt: the data's xdot, or the "
            "solve run's consecutive states",
            "rel_error_is": "||f_model - xdot|| / RMS over the set of ||xdot||",
        },
        "blocks": {b: {"structured_vs_autodiff": {"rel_error": stats(rel[b])}} for b in BLOCKS},
    }
    return {"prediction": rel_pred, "rel": rel}, summary


def analyze_model_only(
    problem: Problem, results_dir: Path, art, samples: int, seed: int, progress: bool, why: str
) -> dict:
    """The analysis without a truth (``why`` says why there is none): the model's one-step
    prediction against its data and against the latest solve run's transitions, and the learned
    A, B against the model's own Jacobian. Writes ``jacobians.json`` and ``.png`` as :func:`analyze`."""
    dataset = dataset_mod.load(art.data_path)
    sets = model_only_sets(problem, results_dir, dataset, samples, seed)
    reason = why.split("analyze: ", 1)[-1]
    out = {
        "problem": problem.name,
        "env": problem.env.id,
        "model_hash": art.model_info.get("hash"),
        "state_offset": [float(v) for v in (problem.model.state_offset or [0.0] * problem.nx)],
        "samples": samples,
        "seed": seed,
        "model_only": True,
        "truth": f"none ({reason}): the model is checked against data only",
        "sets": {},
    }
    computed = {}
    for name, (x, u, xdot, notes) in sets.items():
        if x is None:
            out["sets"][name] = {"skipped": True, "notes": notes}
            continue
        _log(f"{name}: {len(x)} states", progress)
        computed[name], out["sets"][name] = _model_only_set(model_derivatives(art.export_dir, x, u), xdot, notes)
    from snocp.runs.analysis.plots import plot_model_only  # deferred: matplotlib

    return _write(problem, results_dir, out, computed, plot_model_only, samples, seed, progress)


def _finite_json(obj):
    """nan/inf -> None, so the file is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
