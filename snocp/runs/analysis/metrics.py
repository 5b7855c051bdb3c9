"""The analysis' vocabulary and its per-sample metrics, in numpy alone: the blocks, the sources and
references compared (``PAIRS``), the relative Frobenius error, the cosine similarity, the median,
p10 and p90 of a set, and the Spearman rank correlation."""

from __future__ import annotations

import numpy as np

SOURCES = ("structured", "autodiff")
REFERENCES = ("plant_step", "autodiff_vs_plant_step", "structured_vs_secant")
BLOCKS = ("A", "B")
PAIRS = {
    "structured": ("structured", "truth"),
    "autodiff": ("autodiff", "truth"),  # name: (source, reference)
    "plant_step": ("plant_step", "truth"),
    "autodiff_vs_plant_step": ("autodiff", "plant_step"),
    "structured_vs_secant": ("structured", "secant"),
}


def rel_error(J: np.ndarray, T: np.ndarray) -> np.ndarray:
    """||J_k - T_k||_F / ||T_k||_F per sample (nan where T_k = 0)."""
    den = np.linalg.norm(T, axis=(-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, np.linalg.norm(J - T, axis=(-2, -1)) / den, np.nan)


def cosine(J: np.ndarray, T: np.ndarray) -> np.ndarray:
    """<vec J_k, vec T_k> / (||J_k|| ||T_k||) per sample (nan where either is 0)."""
    den = np.linalg.norm(J, axis=(-2, -1)) * np.linalg.norm(T, axis=(-2, -1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, np.sum(J * T, axis=(-2, -1)) / den, np.nan)


def stats(v: np.ndarray) -> dict:
    """{"median", "p10", "p90"} of the finite entries of ``v`` (nan if there are none)."""
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"median": float("nan"), "p10": float("nan"), "p90": float("nan")}
    return {"median": float(np.median(v)), "p10": float(np.percentile(v, 10)), "p90": float(np.percentile(v, 90))}


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """The Spearman rank correlation of ``a`` and ``b`` over their finite pairs (nan with fewer than
    3 pairs, or where either is constant)."""
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return float("nan")
    ra = np.argsort(np.argsort(a[ok])).astype(float)
    rb = np.argsort(np.argsort(b[ok])).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])
