"""Does the structured SQP reach the optimum where exact derivatives do?

For one problem file, every variant below runs on the same seeded episodes in one process (so
step times compare as ratios within the run), and prints success, median and p90 step time,
QPs per step and (for the fallback) the share of SQP iterations taken on the exact tangent:

- ``structured``              the paper's LTV SQP on the learned A, B
- ``structured+fallback``     the same; a stalled iteration finishes its MPC step on the fallback
- ``structured+fallback_hold5`` the same; after a stall the next 5 MPC steps start on the fallback
  (with the problem's ``structured.fallback_tangent``, default ``lagged``: the default setting)
- ``structured+fallback_hold5_doubling`` the same; each stall in a row doubles the hold (to 80 at most)
- ``structured+fallback_hold5_exact`` hold 5, the fallback on the exact tangent J at every iterate
  (0.4's default: ``fallback_tangent: exact``)
- ``structured+fallback_hold5_ABtrials`` the exact fallback with the line search's trial points on
  A, B (0.2's way; the tangent then evaluated once, at the accepted point)
- ``structured+fallback_hold5_lagged`` hold 5, ``fallback_tangent: lagged`` (A, B plus the lagged
  correction J - [A B]; a hold ends on A, B only where their gap to J is within stall_ratio)
- ``structured+fallback_hold5_lagged_timer`` the same, but every hold ends on A, B (the timer alone)
- ``structured+fallback_hold5_lagged_certify`` lagged, and a step that converges on the corrected
  tangent re-takes J and solves once more
- ``structured+fallback_lagged_keep`` lagged, never back to A, B alone (J re-taken at stalls only)
- ``autodiff_sqp``            the same SQP on the exact tangent throughout
- ``autodiff``                IPOPT on the full NLP, exact derivatives

Besides success, the step median's ratio to autodiff_sqp's and QPs per step: ``exact``, the share
of QPs on the fallback (on the lagged fallback that is not a J pass), ``J/step``, the horizon
passes of the exact tangent per MPC step (the fallback's real cost), and the median closed-loop cost.

With ``--jacobian-weight w1,w2,...`` each weight trains its own model (train.jacobian_weight:
the Jacobian-consistency term); the fit cost (validation loss) and the median relative gap
||df/dx - A||_F / ||df/dx||_F on validation samples are printed per model.

    python benchmarks/structured_convergence.py examples/gym_pendulum/swingup.yaml \\
        --episodes 5 --jacobian-weight 0
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from snocp.problem import load_problem
from snocp.runs.pipeline import build

VARIANTS = {
    "structured": ("structured", {"exact_fallback": False}),
    "structured+fallback": ("structured", {"exact_fallback": True, "fallback_hold": 0}),
    "structured+fallback_hold5": ("structured", {"exact_fallback": True, "fallback_hold": 5}),
    "structured+fallback_hold5_doubling": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_hold_max": 80},
    ),
    "structured+fallback_hold5_ABtrials": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_tangent": "exact", "exact_trials": False},
    ),
    "structured+fallback_hold5_lagged": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_tangent": "lagged"},
    ),
    "structured+fallback_hold5_lagged_certify": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_tangent": "lagged", "certify": True},
    ),
    "structured+fallback_hold5_lagged_timer": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_tangent": "lagged", "gap_retry": False},
    ),
    "structured+fallback_lagged_keep": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 10**9, "fallback_tangent": "lagged"},
    ),
    "structured+fallback_hold5_exact": (
        "structured",
        {"exact_fallback": True, "fallback_hold": 5, "fallback_tangent": "exact"},
    ),
    "autodiff_sqp": ("autodiff_sqp", {}),
    "autodiff": ("autodiff", {}),
}
# Controller attributes, not (yet) problem fields: set on the built controller.
CONTROLLER_KEYS = ("exact_trials", "fallback_tangent", "certify", "gap_retry")


def run(problem, results_dir: str, episodes: int, variants: list[str]) -> list[dict]:
    """Every variant on the same seeded episodes, interleaved (episode 0 of every variant, then
    episode 1, ...) in this process, so that load on the machine falls on all variants alike."""
    import torch

    from snocp.control.factory import make_mpc
    from snocp.runs.controller import Controller
    from snocp.runs.episode import episode_setup, run_episode

    torch.set_num_threads(1)
    artifacts = build(problem, results_dir, progress=False)
    ck = artifacts.checkpoint
    if ck.get("jacobian_gap") is None:  # checkpoints from before the consistency term
        from snocp.data.dataset import load as load_dataset
        from snocp.model.train import build_model, relative_jacobian_gap, split

        ds = load_dataset(artifacts.data_path)
        _, va = split(ds, problem.train.val_fraction, problem.train.seed)
        va = va[:2000]
        ck["jacobian_gap"] = relative_jacobian_gap(
            build_model(ck), torch.from_numpy(ds.x[va]).double(), torch.from_numpy(ds.u[va]).double()
        )
    ctrls, eps = {}, {name: [] for name in variants}
    for name in variants:
        mode, overrides = VARIANTS[name]
        overrides = dict(overrides)
        attrs = {k: overrides.pop(k) for k in CONTROLLER_KEYS if k in overrides}
        fields = {f for f in problem.structured.__dataclass_fields__}
        attrs.update({k: overrides.pop(k) for k in list(overrides) if k not in fields})
        p = replace(problem, structured=replace(problem.structured, **overrides))
        ctrls[name] = (p, Controller(p, make_mpc(p, artifacts.export_dir, mode, ck), mode, artifacts))
        for k, v in attrs.items():
            setattr(ctrls[name][1].mpc, k, v)
    for i, (x0, goal, seed) in enumerate(episode_setup(problem, episodes)):
        for name in variants:
            p, ctrl = ctrls[name]
            eps[name].append(run_episode(p, ctrl, i, x0, goal, seed))
    rows = []
    for name in variants:
        e_ = eps[name]
        steps = np.concatenate([[r.step_time for r in e.records[1:]] for e in e_]) * 1e3  # step 0: cold start
        solves = np.concatenate([[r.solves for r in e.records[1:]] for e in e_])
        mpc = ctrls[name][1].mpc
        exact = getattr(mpc, "exact_iterations", 0) if getattr(mpc, "exact_map", None) is not None else 0
        rows.append(
            {
                "variant": name,
                "success": sum(bool(e.success) for e in e_),
                "episodes": len(e_),
                "step_med": float(np.median(steps)),
                "step_p90": float(np.percentile(steps, 90)),
                "qps_mean": float(np.mean(solves)),
                "exact_share": exact / max(1, sum(r.solves for e in e_ for r in e.records)),
                "exact_passes": getattr(mpc, "exact_evaluations", 0) / max(1, sum(len(e.records) for e in e_))
                if getattr(mpc, "exact_map", None) is not None
                else np.nan,
                "cost_med": float(np.median([e.cost for e in e_])),
                "jacobian_weight": problem.train.jacobian_weight,
                "val_loss": ck.get("val_loss"),
                "jacobian_gap": ck.get("jacobian_gap"),
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("problem")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--results-dir", default="results")
    ap.add_argument("--jacobian-weight", default=None, help="comma-separated train.jacobian_weight values")
    ap.add_argument("--horizon", type=int, default=None, help="override ocp.horizon")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--no-offset", action="store_true", help="model.state_offset: null (retrains, as <name>_no_offset)")
    ap.add_argument("--qp-solver", choices=("ipopt", "hpipm"), default=None, help="override structured.qp_solver")
    args = ap.parse_args(argv)
    base = load_problem(args.problem)
    if args.horizon:
        base = replace(base, ocp=replace(base.ocp, horizon=args.horizon))
    if args.qp_solver:
        base = replace(base, structured=replace(base.structured, qp_solver=args.qp_solver))
    if args.no_offset:
        base = replace(base, name=base.name + "_no_offset", model=replace(base.model, state_offset=None))
    weights = (
        [float(w) for w in args.jacobian_weight.split(",")] if args.jacobian_weight else [base.train.jacobian_weight]
    )
    variants = args.variants.split(",")
    print(f"{base.name} (horizon {base.ocp.horizon}), {args.episodes} episodes, variants interleaved in one process")
    print(
        f"{'jac_w':>7} {'val_loss':>10} {'A gap':>7} {'variant':>20} {'success':>8} {'step med':>9} "
        f"{'p90':>7} {'x autodiff_sqp':>14} {'QPs':>5} {'exact':>6} {'J/step':>6} {'cost med':>9}"
    )
    for w in weights:
        problem = replace(base, train=replace(base.train, jacobian_weight=w))
        rows = run(problem, args.results_dir, args.episodes, variants)
        ref = next((r["step_med"] for r in rows if r["variant"] == "autodiff_sqp"), np.nan)
        for r in rows:
            gap = r["jacobian_gap"]
            print(
                f"{w:7.3g} {r['val_loss']:10.3g} {'' if gap is None else f'{gap:.3f}':>7} {r['variant']:>20} "
                f"{r['success']:>4}/{r['episodes']:<3} {r['step_med']:9.2f} {r['step_p90']:7.2f} "
                f"{r['step_med'] / ref:14.2f} {r['qps_mean']:5.2f} {r['exact_share']:6.2f} {r['exact_passes']:6.2f} "
                f"{r['cost_med']:9.4g}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
