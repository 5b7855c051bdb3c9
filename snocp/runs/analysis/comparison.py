"""The model's derivatives against the truth at one set of states: :func:`compare` evaluates the
structured A, B, the autodiff Jacobian, the plant step, the truth and the secant per sample, and
:func:`summarize` reduces them to the per-block statistics that ``jacobians.json`` holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from snocp.model import export
from snocp.model.export import offset_error
from snocp.problem import Problem
from snocp.runs.analysis.batch import as_batch, jacobian_function, mapped
from snocp.runs.analysis.metrics import BLOCKS, PAIRS, REFERENCES, SOURCES, cosine, rel_error, spearman, stats
from snocp.runs.analysis.truth import Truth


def model_derivatives(export_dir: str | Path, x: np.ndarray, u: np.ndarray) -> dict:
    """At each (x_k, u_k): structured (A, B), autodiff (df/dx, df/du) and the prediction f.

    Returns {"structured": (A (S,N,N), B (S,N,M)), "autodiff": (Jx, Ju), "f": (S, N)}.
    """
    export_dir = Path(export_dir)
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    nx, nu = x.shape[1], u.shape[1]
    AB = export.load_function(export_dir / export.FUNCTION_FILES["AB"])
    f = export.load_function(export_dir / export.FUNCTION_FILES["autodiff"])
    (A, B), (Jx, Ju, F) = mapped(AB, x, u), mapped(jacobian_function(f, nx, nu), x, u)
    return {"structured": (A, B), "autodiff": (Jx, Ju), "f": F[:, :, 0]}


def compare(
    problem: Problem, export_dir: str | Path, x, u, x_offset=None, scale=None, truth: Truth | None = None
) -> dict:
    """Per-sample derivatives and errors at (x, u): the core of :func:`analyze`.

    Returns arrays: ``J[source][block]`` (the derivatives, sources structured, autodiff,
    plant_step, truth, secant); ``rel``, ``abs`` and ``cos[name][block]`` (relative and absolute
    Frobenius error, cosine) for the comparisons in ``PAIRS``; ``f`` (model prediction), ``xdot``
    (the plant's one-step quotient) and ``distance`` from x_o (entries divided by ``scale``).
    The truth is the plant's true dynamics, or without them the finite-difference plant step
    (see the package docstring); ``truth`` reuses one (analyze passes its own).
    """
    x, u, _ = as_batch(problem, x, u)
    xo = np.zeros(problem.nx) if x_offset is None else np.asarray(x_offset, dtype=np.float64)
    own = truth is None
    truth = Truth(problem) if own else truth
    try:
        model = model_derivatives(export_dir, x, u)
        step = truth.step(x, u)
        Ap, Bp, xdot = step
        At, Bt = truth.jacobians(x, u, step)
        As, Bs = truth.secant(x, u, xo)
    finally:
        if own:
            truth.close()
    J = {
        "structured": dict(zip(BLOCKS, model["structured"])),
        "autodiff": dict(zip(BLOCKS, model["autodiff"])),
        "plant_step": {"A": Ap, "B": Bp},
        "truth": {"A": At, "B": Bt},
        "secant": {"A": As, "B": Bs},
    }
    pairs = PAIRS
    rel = {n: {b: rel_error(J[s][b], J[r][b]) for b in BLOCKS} for n, (s, r) in pairs.items()}
    abs_ = {n: {b: np.linalg.norm(J[s][b] - J[r][b], axis=(-2, -1)) for b in BLOCKS} for n, (s, r) in pairs.items()}
    cos = {n: {b: cosine(J[s][b], J[r][b]) for b in BLOCKS} for n, (s, r) in pairs.items()}
    scale = np.ones(problem.nx) if scale is None else np.where(np.asarray(scale) > 0, scale, 1.0)
    dist = np.linalg.norm(offset_error(x.T, xo, problem.model.wrap_indices).T / scale, axis=1)  # as the model's offset
    return {
        "x": x,
        "u": u,
        "J": J,
        "rel": rel,
        "abs": abs_,
        "cos": cos,
        "f": model["f"],
        "xdot": xdot,
        "distance": dist,
    }


def summarize(c: dict, bins: int = 4) -> dict:
    """The statistics of :func:`compare`'s output ``c``: per block and comparison, the one-step
    prediction, and the A-block error in ``bins`` quantile bins of the distance from x_o."""
    blocks = {
        b: {
            n: {
                "rel_error": stats(c["rel"][n][b]),
                "abs_error": stats(c["abs"][n][b]),
                "cosine": stats(c["cos"][n][b]),
                "ref_norm": stats(np.linalg.norm(c["J"][PAIRS[n][1]][b], axis=(-2, -1))),
            }
            for n in (*SOURCES, *REFERENCES)
        }
        for b in BLOCKS
    }
    err = np.linalg.norm(c["f"] - c["xdot"], axis=1)
    rms = float(np.sqrt(np.mean(np.sum(c["xdot"] ** 2, axis=1))))
    rel_pred = err / rms if rms > 0 else np.full(len(err), np.nan)
    d = c["distance"]
    edges = np.quantile(d, np.linspace(0, 1, bins + 1))
    which = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, bins - 1)
    table = []
    for k in range(bins):
        m = which == k
        row = {"distance_low": float(edges[k]), "distance_high": float(edges[k + 1]), "count": int(m.sum())}
        for n in ("structured", "autodiff", "structured_vs_secant"):
            row[n] = float(np.median(c["rel"][n]["A"][m])) if m.any() else float("nan")
        table.append(row)
    return {
        "count": int(len(c["x"])),
        "blocks": blocks,
        "prediction": {
            "rel_error": stats(rel_pred),
            "rmse": float(np.sqrt(np.mean(err**2))),
            "rms_xdot": rms,
            "truth": "the plant's one-step quotient (x_next - x) / dt, what the data holds",
            "rel_error_is": "||f_model - xdot|| / RMS over the set of ||xdot||",
        },
        "distance_from_offset": {
            "bins": table,
            "spearman_A_rel_error": {
                n: spearman(d, c["rel"][n]["A"]) for n in ("structured", "autodiff", "structured_vs_secant")
            },
        },
    }
