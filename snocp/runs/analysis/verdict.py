"""The verdict of the analysis: plain-language lines on whether the learned model is good enough
to tune a controller on, from the medians over the training data's states and the rules of thumb
below (docs/own-system.md)."""

from __future__ import annotations

# Rules of thumb for the verdict (medians over the training data's states; see docs/own-system.md).
PREDICTION_GOOD, PREDICTION_POOR = 0.05, 0.25  # one-step ||f - xdot|| / rms||xdot||
JACOBIAN_GOOD, JACOBIAN_POOR = 0.2, 0.5  # relative Frobenius error of a df/dx block


def _fit_lines(pred: float) -> list[str]:
    if pred <= PREDICTION_GOOD:
        return [f"- the fit is good: one-step error {pred:.2g} of the xdot scale"]
    if pred <= PREDICTION_POOR:
        return [f"- the fit is fair: one-step error {pred:.2g} of the xdot scale; more data or epochs may help"]
    return [
        f"- the fit is poor: one-step error {pred:.2g} of the xdot scale; fix the data and training "
        "(data.start_low/high, data.hold_steps, train.epochs, train.normalize_loss) before the controller"
    ]


def _closed_loop_line(result: dict, pred: float) -> str:
    """The model-only verdict's line on the closed-loop transitions (or why they were not checked)."""
    cl = result["sets"].get("closed_loop")
    if cl and not cl.get("skipped"):
        # RMS over the set, not the median: a closed loop spends most steps settled at the
        # goal, where any model with x_o there is exact, and the median would hide the swing.
        c = cl["prediction"]["rmse"] / max(cl["prediction"]["rms_xdot"], 1e-300)
        worse = c > max(2 * pred, PREDICTION_GOOD)
        return (
            f"- on the states the structured controller visited the one-step error is {c:.2g} "
            "(RMS over the run's transitions)"
            + (
                "; the controller goes where the data is thin: collect there (data.start_low/high, data.aggregation)"
                if worse
                else ", as on the training data"
            )
        )
    return "- closed loop not checked: " + (
        "no plant to run (data.source alone)"
        if result["env"] is None
        else "run `snocp solve` first, then analyze again"
    )


def _model_only_lines(result: dict, s: dict, pred: float) -> list[str]:
    """The verdict without a truth: the fit, the closed loop, and A against the model's own Jacobian."""
    lines = [*_fit_lines(pred), _closed_loop_line(result, pred)]
    lines.append("- the model's derivative against the plant's: not checked (no truth)")
    own = s["blocks"]["A"]["structured_vs_autodiff"]["rel_error"]["median"]
    if own > JACOBIAN_POOR:
        lines.append(
            f"- the learned A is {own:.2g} off the model's own Jacobian (a secant through x_o): the "
            "structured mode leans on its exact-tangent fallback; model.state_offset at the goal "
            "makes A exact there"
        )
    else:
        lines.append(f"- the learned A is {own:.2g} off the model's own Jacobian: the structured SQP can use it")
    return lines


def _truth_lines(s: dict, pred: float) -> list[str]:
    """The verdict against the truth: the fit, the exact derivative and the learned A."""
    exact = s["blocks"]["A"]["autodiff_vs_plant_step"]["rel_error"]["median"]
    learned = s["blocks"]["A"]["structured"]["rel_error"]["median"]
    lines = _fit_lines(pred)
    if exact <= JACOBIAN_GOOD:
        lines.append(
            f"- the model's exact derivative matches the plant's ({exact:.2g} off): gradient MPC can work on it"
        )
    elif exact <= JACOBIAN_POOR:
        lines.append(
            f"- the model's exact derivative is {exact:.2g} off the plant's: expect a model-limited controller"
        )
    else:
        lines.append(
            f"- the model's exact derivative is {exact:.2g} off the plant's: gradient MPC on it is unlikely to "
            "work; improve the model first"
        )
    if learned > JACOBIAN_POOR:
        lines.append(
            f"- the learned A is {learned:.2g} off the Jacobian (a secant through x_o): the structured mode "
            "leans on its exact-tangent fallback; model.state_offset at the goal makes A exact there"
        )
    else:
        lines.append(f"- the learned A is {learned:.2g} off the Jacobian: the structured SQP can use it directly")
    return lines


def verdict(result: dict) -> list[str]:
    """Plain-language lines: is the learned model good enough to tune a controller on?"""
    s = result["sets"].get("data")
    if not s or s.get("skipped"):
        return ["verdict: no data set analysed"]
    pred = s["prediction"]["rel_error"]["median"]
    lines = ["verdict (training states, medians):"]
    if result.get("model_only"):
        return lines + _model_only_lines(result, s, pred)
    return lines + _truth_lines(s, pred)
