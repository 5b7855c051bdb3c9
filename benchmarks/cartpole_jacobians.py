"""Do A and B approximate the Jacobians? The cart-pole answer, at named states.

Builds (or loads from the cache) the model of a cart-pole problem file and prints, at hanging,
mid-swing and upright states, the theta_ddot row of the learned A, of the autodiff Jacobian of
the same network, and of the true Jacobian (``snocp.runs.analyze.true_jacobians``: ``casadi.jacobian``
of the plant's vector field), with the relative Frobenius error of A and
of the autodiff Jacobian against the truth (over the whole 4x4 block).

    python benchmarks/cartpole_jacobians.py problems/cartpole_swingup.yaml [--results-dir DIR]
"""

from __future__ import annotations

import argparse

import casadi as ca
import numpy as np

from snocp.model import export
from snocp.problem import load_problem
from snocp.runs.analyze import true_jacobians
from snocp.runs.pipeline import build

STATES = {"hanging": [0.0, 0.0, 0.05, 0.0], "mid-swing": [0.0, 0.0, 1.5, 2.0], "upright": [0.0, 0.0, 3.1, 0.0]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("problem")
    ap.add_argument("--results-dir", default="results")
    args = ap.parse_args()
    problem = load_problem(args.problem)
    art = build(problem, args.results_dir)
    AB = export.load_function(art.export_dir / "AB.casadi")
    f = export.load_function(art.export_dir / "dynamics_autodiff.casadi")
    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    J = ca.Function("J", [x, u], [ca.jacobian(f(x, u), x)])
    print(f"model.state_offset = {problem.model.state_offset}")
    print(
        f"{'state':>10}  {'A[3,:] learned':>30}  {'autodiff df/dx[3,:]':>30}  {'true df/dx[3,:]':>30}  "
        f"{'relerr A':>8}  {'relerr AD':>9}"
    )
    for name, xs in STATES.items():
        A = np.array(AB(xs, 0.0)[0])
        Jad = np.array(J(xs, 0.0))
        At, _ = true_jacobians(problem, xs, [0.0])
        rel = lambda M, At=At: np.linalg.norm(M - At) / np.linalg.norm(At)
        row = lambda M: np.array2string(M[3], precision=2, suppress_small=True)  # noqa: E731
        print(f"{name:>10}  {row(A):>30}  {row(Jad):>30}  {row(At):>30}  {rel(A):8.3f}  {rel(Jad):9.3f}")


if __name__ == "__main__":
    main()
