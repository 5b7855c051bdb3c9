"""The printed form of an analysis result (what ``snocp analyze`` prints): the per-set, per-block,
per-source table, the error by distance from x_o, the one-step prediction lines and the verdict;
or, without a truth, the model-only table."""

from __future__ import annotations

import math

from snocp.runs.analysis.metrics import BLOCKS, REFERENCES, SOURCES
from snocp.runs.analysis.verdict import verdict

JACOBIAN_HEAD = [
    "set",
    "n",
    "block",
    "source",
    "relerr med",
    "p10",
    "p90",
    "cos med",
    "cos p10",
    "cos p90",
    "abserr med",
    "|ref| med",
]
DISTANCE_HEAD = ["set", "distance", "n", "structured", "autodiff", "vs secant"]
REFERENCE_NOTE = (
    "(reference is the true Jacobian, except: autodiff_vs_plant_step against plant_step, the Jacobian of "
    "the plant's one-step (x_next - x)/dt that the data holds; structured_vs_secant (A only: B_sec is "
    "the true B) "
    "against the secant split through x_o. |ref|: Frobenius norm of the reference)"
)


def fmt(v) -> str:
    """A figure to 3 significant digits, "nan" for None and non-finite ones."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "nan"
    return f"{v:.3g}"


def aligned_rows(head: list[str], rows: list[list[str]], left=(0,)) -> str:
    """``head``, a rule and ``rows`` in columns as wide as their widest cell; the ``left`` columns
    left-aligned, the others right-aligned, two spaces apart."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]

    def line(cells):
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(head), line(["-" * w for w in widths]), *[line(r) for r in rows]])


def _table_model_only(result: dict) -> str:
    out = [
        f"model check: {result['problem']} ({result['env']}), model {result['model_hash']}",
        f"truth: {result['truth']}",
    ]
    head = ["set", "n", "one-step relerr med", "p90", "A vs own Jacobian med", "p90", "B vs own Jacobian med", "p90"]
    rows = []
    for name, s in result["sets"].items():
        if s.get("skipped"):
            continue
        p, a, b = (
            s["prediction"]["rel_error"],
            s["blocks"]["A"]["structured_vs_autodiff"]["rel_error"],
            s["blocks"]["B"]["structured_vs_autodiff"]["rel_error"],
        )
        rows.append(
            [
                name,
                str(s["count"]),
                fmt(p["median"]),
                fmt(p["p90"]),
                fmt(a["median"]),
                fmt(a["p90"]),
                fmt(b["median"]),
                fmt(b["p90"]),
            ]
        )
    out.append(aligned_rows(head, rows))
    for name, s in result["sets"].items():
        out += [f"{name}: {note}" for note in s["notes"]]
    out.append(
        "not checked: the model's Jacobians against the plant's (register a Plant with a vector_field or a "
        "state_setter, docs/own-system.md)"
    )
    out.append("")
    out += verdict(result)
    return "\n".join(out)


def _jacobian_rows(result: dict) -> list[list[str]]:
    """One row per analysed set, block and comparison (B has no secant row: B_sec is the true B)."""
    rows = []
    for set_name, s in result["sets"].items():
        if s.get("skipped"):
            continue
        for block in BLOCKS:
            for n in (*SOURCES, *REFERENCES):
                if block == "B" and n == "structured_vs_secant":
                    continue  # B_sec is the true B: the row would repeat "structured"
                e = s["blocks"][block][n]
                r, c = e["rel_error"], e["cosine"]
                rows.append(
                    [
                        set_name,
                        str(s["count"]),
                        block,
                        n,
                        fmt(r["median"]),
                        fmt(r["p10"]),
                        fmt(r["p90"]),
                        fmt(c["median"]),
                        fmt(c["p10"]),
                        fmt(c["p90"]),
                        fmt(e["abs_error"]["median"]),
                        fmt(e["ref_norm"]["median"]),
                    ]
                )
    return rows


def _distance_rows(result: dict) -> list[list[str]]:
    """Per analysed set: the A-block error's median in each distance bin, then Spearman's rho."""
    rows = []
    for set_name, s in result["sets"].items():
        if s.get("skipped"):
            continue
        d = s["distance_from_offset"]
        for b in d["bins"]:
            rows.append(
                [
                    set_name,
                    f"{b['distance_low']:.2f}-{b['distance_high']:.2f}",
                    str(b["count"]),
                    fmt(b["structured"]),
                    fmt(b["autodiff"]),
                    fmt(b["structured_vs_secant"]),
                ]
            )
        rho = d["spearman_A_rel_error"]
        rows.append(
            [set_name, "rho", "", fmt(rho["structured"]), fmt(rho["autodiff"]), fmt(rho["structured_vs_secant"])]
        )
    return rows


def _prediction_lines(result: dict) -> list[str]:
    """Per set: the one-step prediction error and the set's further notes, or why it was skipped."""
    out = []
    for set_name, s in result["sets"].items():
        if s.get("skipped"):
            out.append(f"{set_name}: {'; '.join(s['notes'])}")
            continue
        p = s["prediction"]
        extra = f", replay max |dxdot| {s['replay_max_abs_error']:.2g}" if "replay_max_abs_error" in s else ""
        out.append(
            f"{set_name}: one-step prediction ||f - xdot|| / rms||xdot||: "
            f"median {fmt(p['rel_error']['median'])} (p90 {fmt(p['rel_error']['p90'])}); "
            f"rmse {fmt(p['rmse'])}, rms||xdot|| {fmt(p['rms_xdot'])}{extra}"
        )
        for note in s["notes"][1:]:
            out.append(f"  note: {note}")
    return out


def table(result: dict) -> str:
    """A fixed-width table of the per-set, per-block, per-source figures."""
    if result.get("model_only"):
        return _table_model_only(result)
    out = [
        f"jacobians: {result['problem']} ({result['env']}), model {result['model_hash']}, "
        f"x_o = {[round(v, 4) for v in result['state_offset']]}",
        f"truth: {result['truth']}",
        aligned_rows(JACOBIAN_HEAD, _jacobian_rows(result), left={0, 2, 3}),
        REFERENCE_NOTE,
        "",
        "A-block relative error (median) by distance from x_o, quartile bins; Spearman rho(distance, error):",
        aligned_rows(DISTANCE_HEAD, _distance_rows(result)),
        "",
        *_prediction_lines(result),
    ]
    if not result["secant"]["valid"]:
        out.append(f"secant reference not a valid split: f(x_o, 0) = {result['secant']['f_at_offset']}")
    out.append("")
    out += verdict(result)
    return "\n".join(out)
