"""Do the learned A, B approximate the plant's Jacobians df/dx, df/du?

The structured model is xdot = A(x, u) (x - x_o) + B(x, u) u, and the structured MPC uses A and
B as the constraint Jacobians. Nothing in training asks A to be df/dx: the loss only sees the
product A (x - x_o) + B u. This module measures how far apart they are, at three sets of states:

- ``random``: states uniform in the OCP's state box (where a bound is infinite, the dataset's
  1st-99th percentile) and controls uniform in its control box;
- ``data``: samples of the training set (the distribution the model was fitted on);
- ``closed_loop``: the states and controls the ``structured`` controller visited, read from
  ``<results>/<problem>/steps.csv`` as written by ``snocp solve`` (skipped if absent); and, for
  contrast, ``closed_loop_autodiff``: those the ``autodiff`` controller visited, if present.

The truth comes from the plant's spec (:class:`snocp.Plant`), for any plant:

- with true dynamics (``Plant.vector_field``): :func:`true_jacobians` is ``casadi.jacobian`` of
  the continuous-time vector field (:func:`snocp.control.factory.true_dynamics` with ``dt`` None), and the
  ``plant_step`` reference is ``casadi.jacobian`` of the plant's one-step map over ``env.dt`` as
  the quotient (x_next - x) / dt (``true_dynamics(problem, dt)``: the plant's own integrator and
  substeps; the mountain car's discrete map without its clipping);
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

``analyze`` writes ``<results>/<problem>/jacobians.json`` and ``jacobians.png``; ``table``
formats the result for printing.
"""

from __future__ import annotations

import csv
import inspect
import json
import math
import sys
from pathlib import Path

import casadi as ca
import numpy as np

from snocp.control.factory import has_oracle, true_dynamics
from snocp.data import collect as data_mod
from snocp.data import dataset as dataset_mod
from snocp.model import export
from snocp.model.export import offset_error
from snocp.plants.constructor import env_constructor
from snocp.problem import ConfigError, Problem
from snocp.runs import folders as runs
from snocp.runs.folders import latest
from snocp.runs.pipeline import build
from snocp.util.artifacts import atomic_path, write_json

SETS = ("random", "data", "closed_loop")  # and closed_loop_autodiff when steps.csv has autodiff rows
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
FD_STEP = 1e-6  # central finite-difference step of the simulator's plant step (a float64 state)
FD_STEP_FLOAT32 = 1e-3  # the same where the simulator's state is only float32 (its observation)
SECANT_NODES = 8  # Gauss-Legendre nodes of the secant integral


def _log(msg: str, progress: bool) -> None:
    if progress:
        print(f"analyze: {msg}", file=sys.stderr, flush=True)


def _batch(problem: Problem, x, u) -> tuple[np.ndarray, np.ndarray, bool]:
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    single = x.ndim == 1
    x = x.reshape(-1, problem.nx)
    u = u.reshape(-1, problem.nu)
    if len(x) != len(u):
        raise ValueError(f"x has {len(x)} states but u has {len(u)} controls")
    return x, u, single


# ----------------------------------------------------------------------------- the plant
def missing_truth(problem: Problem) -> str | None:
    """Why ``problem`` has nothing to compare the model's Jacobians with (one line), or None."""
    setup = problem.plant
    how = (
        "register a snocp.Plant for it with a vector_field (true dynamics in CasADi) or a state_setter "
        "(then finite differences of the simulator are the truth), see docs/own-system.md"
    )
    if setup is None:
        return (
            f"{problem.path}: analyze: the problem has no plant (data.source without env.id), so there is no "
            f"truth to compare the model's Jacobians with; name the plant in env.id and {how}"
        )
    plant = setup.plant
    if plant.has_dynamics or plant.can_set_state:
        return None
    return (
        f"{problem.path}: analyze: {plant.id} has neither true dynamics nor a state setter, so there is no "
        f"truth to compare the model's Jacobians with; {how}"
    )


def _jacobian_function(f: ca.Function, nx: int, nu: int) -> ca.Function:
    """(x, u) -> (df/dx, df/du, f) of a CasADi (x, u) -> xdot."""
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    y = f(x, u)
    return ca.Function("jacobians", [x, u], [ca.jacobian(y, x), ca.jacobian(y, u), y])


def _mapped(fn: ca.Function, x: np.ndarray, u: np.ndarray) -> list[np.ndarray]:
    """Every output of ``fn`` at the S columns (x_k, u_k), evaluated by ``fn.map(S)``, as (S, rows, cols)."""
    S = len(x)
    if S == 0:
        return [np.zeros((0, fn.size1_out(i), fn.size2_out(i))) for i in range(fn.n_out())]
    outs = fn.map(S)(x.T, u.T)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    # map() concatenates matrix outputs horizontally: block k is columns k*cols..(k+1)*cols.
    return [np.array(M).reshape(fn.size1_out(i), S, fn.size2_out(i)).transpose(1, 0, 2) for i, M in enumerate(outs)]


def _dynamics(problem: Problem, dt: float | None = None) -> ca.Function:
    if not has_oracle(problem):
        raise ValueError(
            f"{problem.path}: no true dynamics for {problem.env.id} "
            "(register a snocp.Plant with a vector_field, see docs/own-system.md)"
        )
    return true_dynamics(problem, dt)


def true_vector_field(problem: Problem, x, u) -> np.ndarray:
    """The plant's continuous-time f(x, u) (its ``Plant.vector_field``), (S, N) at x (S, N), u (S, M)."""
    x, u, single = _batch(problem, x, u)
    out = _mapped(_dynamics(problem), x, u)[0][:, :, 0]
    return out[0] if single else out


def true_jacobians(problem: Problem, x, u) -> tuple[np.ndarray, np.ndarray]:
    """The plant's true df/dx (S, N, N) and df/du (S, N, M) at states x (S, N), controls u (S, M).

    ``casadi.jacobian`` of the continuous-time vector field (``snocp.control.factory.true_dynamics``), for any
    plant with true dynamics; 1-D x and u give (N, N) and (N, M).
    """
    x, u, single = _batch(problem, x, u)
    A, B, _ = _mapped(_jacobian_function(_dynamics(problem), problem.nx, problem.nu), x, u)
    return (A[0], B[0]) if single else (A, B)


def _secant(jacobians, x: np.ndarray, u: np.ndarray, xo: np.ndarray, nu: int) -> tuple[np.ndarray, np.ndarray]:
    """The secant split of the field whose (df/dx, df/du) at batches is ``jacobians(x, u)``."""
    nodes, weights = np.polynomial.legendre.leggauss(SECANT_NODES)
    s, w = (nodes + 1) / 2, weights / 2
    S, nx = x.shape
    xs = np.concatenate([xo + si * (x - xo) for si in s])
    A, _ = jacobians(xs, np.zeros((len(xs), nu)))
    A = np.tensordot(w, A.reshape(len(s), S, nx, nx), axes=1)
    _, B = jacobians(x, u)
    return A, B


def secant_jacobians(problem: Problem, x, u, x_offset) -> tuple[np.ndarray, np.ndarray]:
    """The natural secant split of a control-affine plant f(x, u) = f0(x) + G(x) u through x_o.

    A_sec(x) = int_0^1 df/dx(x_o + s (x - x_o), 0) ds, the secant of the drift f0 = f(., 0), and
    B_sec(x, u) = df/du(x, u) (= G(x)), so that A_sec (x - x_o) + B_sec u = f(x, u) - f(x_o, 0).
    (Gauss-Legendre quadrature with ``SECANT_NODES`` nodes, of :func:`true_jacobians`.)
    """
    x, u, single = _batch(problem, x, u)
    xo = np.asarray(x_offset, dtype=np.float64).reshape(1, problem.nx)
    A, B = _secant(lambda xs, us: true_jacobians(problem, xs, us), x, u, xo, problem.nu)
    return (A[0], B[0]) if single else (A, B)


def _central_fd(fn, z: np.ndarray, h: float) -> np.ndarray:
    """d fn / d z at z, (n_out, n_in), by central differences."""
    cols = []
    for i in range(len(z)):
        e = np.zeros_like(z)
        e[i] = h
        cols.append((fn(z + e) - fn(z - e)) / (2 * h))
    return np.stack(cols, axis=1)


class SimulatorStep:
    """The simulator's own one-step quotient (x_next - x) / dt, through the state-setter protocol.

    One env of ``problem.plant.make()``; each evaluation resets it to x with
    ``reset(options={"state": x})``, steps it once with u and reads the state back with
    :func:`snocp.data.collect.plant_state`. The finite-difference step is ``FD_STEP`` where that state is
    float64, ``FD_STEP_FLOAT32`` where it is only float32 (probed with one step at construction).
    """

    def __init__(self, problem: Problem, h: float | None = None):
        setup = problem.plant
        if setup is None or not setup.plant.can_set_state:
            raise ValueError(
                f"{problem.path}: {problem.env.id} has no state setter (Plant.state_setter), so its "
                "one-step map cannot be differenced (see docs/own-system.md)"
            )
        self.nx, self.dt = problem.nx, float(problem.env.dt)
        self.env = setup.make()
        try:
            space = self.env.action_space
            self.lo, self.hi = space.low.astype(np.float64), space.high.astype(np.float64)
            if h is None:
                obs, _ = self.env.reset(seed=0)
                obs, *_ = self.env.step(np.clip(np.zeros(problem.nu), self.lo, self.hi).astype(space.dtype))
                state = getattr(self.env.unwrapped, "state", None)
                exact = state is not None and np.shape(state) == np.shape(obs) and np.asarray(state).dtype == np.float64
                h = FD_STEP if exact or np.asarray(obs).dtype == np.float64 else FD_STEP_FLOAT32
        except BaseException:
            self.env.close()
            raise
        self.h = float(h)

    def quotient(self, z: np.ndarray) -> np.ndarray:
        x = z[: self.nx]
        self.env.reset(options={"state": x})
        obs, *_ = self.env.step(z[self.nx :])
        return (data_mod.plant_state(self.env, obs) - x) / self.dt

    def __call__(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dg/dx (S, N, N), dg/du (S, N, M), g (S, N)) at batches x (S, N), u (S, M). The
        Jacobians are taken with u moved 2h inside the action box, so that the differences do not
        straddle the env's clipping; g at u as given."""
        nx, h = self.nx, self.h
        Js, gs = [], []
        for xi, ui in zip(x, u):
            inside = np.clip(ui, self.lo + 2 * h, self.hi - 2 * h)
            Js.append(_central_fd(self.quotient, np.concatenate([xi, inside]), h))
            gs.append(self.quotient(np.concatenate([xi, ui])))
        J = np.array(Js).reshape(len(x), nx, -1)
        return J[:, :, :nx], J[:, :, nx:], np.array(gs).reshape(len(x), nx)

    def close(self) -> None:
        self.env.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def plant_step(problem: Problem, x, u, h: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant's own one-step difference quotient g(x, u) = (x_next - x) / dt, what the data holds.

    Returns (dg/dx (S, N, N), dg/du (S, N, M), g (S, N)). With true dynamics: ``casadi.jacobian``
    of the plant's one-step map over ``env.dt`` (``snocp.control.factory.true_dynamics(problem, dt)``);
    without, central finite differences (step ``h``, default by the state's precision) of one
    step of the simulator through the state setter (:class:`SimulatorStep`).
    """
    x, u, single = _batch(problem, x, u)
    if has_oracle(problem):
        f = true_dynamics(problem, problem.env.dt)
        A, B, g = _mapped(_jacobian_function(f, problem.nx, problem.nu), x, u)
        g = g[:, :, 0]
    else:
        with SimulatorStep(problem, h) as sim:
            A, B, g = sim(x, u)
    return (A[0], B[0], g[0]) if single else (A, B, g)


def _substeps(problem: Problem) -> int | None:
    """The integrator's substeps of the plant step (the env keyword ``Plant.substeps_kwarg``)."""
    setup = problem.plant
    key = setup.plant.substeps_kwarg
    if not key:
        return None
    if key in setup.kwargs:
        return int(setup.kwargs[key])
    try:
        default = inspect.signature(env_constructor(setup.plant.id)).parameters[key].default
    except (TypeError, ValueError, KeyError):
        return None
    return int(default) if isinstance(default, (int, float)) and not isinstance(default, bool) else None


class _Truth:
    """The reference derivatives of :func:`compare`: the true dynamics where the plant has them,
    else the simulator's finite-difference plant step (which then is the truth as well)."""

    def __init__(self, problem: Problem):
        why = missing_truth(problem)
        if why is not None:
            raise ConfigError(why)
        self.problem = problem
        self.dynamics = has_oracle(problem)
        self.sim = None if self.dynamics else SimulatorStep(problem)

    @property
    def description(self) -> str:
        plant = self.problem.plant.plant
        if self.dynamics:
            vf = plant.vector_field
            name = f"{getattr(vf, '__module__', '?')}.{getattr(vf, '__qualname__', repr(vf))}"
            doc = (inspect.getdoc(vf) or "").strip().splitlines()
            integ = plant.integrator
            integ = integ if isinstance(integ, str) else getattr(integ, "__name__", "?")
            substeps = _substeps(self.problem)
            return (
                f"casadi.jacobian of the continuous-time vector field {name}"
                + (f" ({doc[0].rstrip('.')})" if doc else "")
                + f"; plant_step: casadi.jacobian of its one-step map over dt = {self.problem.env.dt:g} "
                f"({integ}" + (f", {substeps} substeps" if substeps is not None else "") + "), (x_next - x) / dt"
            )
        return (
            f"no true dynamics for {plant.id} (no Plant.vector_field): the truth is the plant_step reference, "
            f"central finite differences (h = {self.sim.h:g}) of one simulator step (x_next - x) / dt through the "
            "state setter, so plant_step is 0 and autodiff_vs_plant_step repeats autodiff (register a "
            "vector_field for the continuous-time truth, docs/own-system.md)"
        )

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f (S, N) of the truth: the vector field, or the simulator's one-step quotient."""
        if self.dynamics:
            return true_vector_field(self.problem, x, u)
        return np.array([self.sim.quotient(np.concatenate([xi, ui])) for xi, ui in zip(x, u)])

    def step(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return plant_step(self.problem, x, u) if self.dynamics else self.sim(x, u)

    def jacobians(self, x: np.ndarray, u: np.ndarray, step: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        if self.dynamics:
            return true_jacobians(self.problem, x, u)
        A, B, _ = step if step is not None else self.sim(x, u)
        return A, B

    def secant(self, x: np.ndarray, u: np.ndarray, xo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wrap = self.problem.model.wrap_indices
        if wrap:  # the model's secant runs from x_o to the equivalent state within half a turn of it
            x = xo.reshape(1, -1) + offset_error(np.atleast_2d(x).T, xo, wrap).T
        if self.dynamics:
            return secant_jacobians(self.problem, x, u, xo)
        return _secant(self.jacobians, x, u, xo.reshape(1, -1), self.problem.nu)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()


# ----------------------------------------------------------------------------- the model
def model_derivatives(export_dir: str | Path, x: np.ndarray, u: np.ndarray) -> dict:
    """At each (x_k, u_k): structured (A, B), autodiff (df/dx, df/du) and the prediction f.

    Returns {"structured": (A (S,N,N), B (S,N,M)), "autodiff": (Jx, Ju), "f": (S, N)}.
    """
    export_dir = Path(export_dir)
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    nx, nu = x.shape[1], u.shape[1]
    AB = export.load_function(export_dir / export.MODE_FILES["AB"])
    f = export.load_function(export_dir / export.MODE_FILES["autodiff"])
    (A, B), (Jx, Ju, F) = _mapped(AB, x, u), _mapped(_jacobian_function(f, nx, nu), x, u)
    return {"structured": (A, B), "autodiff": (Jx, Ju), "f": F[:, :, 0]}


# ----------------------------------------------------------------------------- metrics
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


def _stats(v: np.ndarray) -> dict:
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"median": float("nan"), "p10": float("nan"), "p90": float("nan")}
    return {"median": float(np.median(v)), "p10": float(np.percentile(v, 10)), "p90": float(np.percentile(v, 90))}


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return float("nan")
    ra = np.argsort(np.argsort(a[ok])).astype(float)
    rb = np.argsort(np.argsort(b[ok])).astype(float)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def compare(
    problem: Problem, export_dir: str | Path, x, u, x_offset=None, scale=None, truth: _Truth | None = None
) -> dict:
    """Per-sample derivatives and errors at (x, u): the core of :func:`analyze`.

    Returns arrays: ``J[source][block]`` (the derivatives, sources structured, autodiff,
    plant_step, truth, secant); ``rel``, ``abs`` and ``cos[name][block]`` (relative and absolute
    Frobenius error, cosine) for the comparisons in ``PAIRS``; ``f`` (model prediction), ``xdot``
    (the plant's one-step quotient) and ``distance`` from x_o (entries divided by ``scale``).
    The truth is the plant's true dynamics, or without them the finite-difference plant step
    (see the module docstring); ``truth`` reuses one (analyze passes its own).
    """
    x, u, _ = _batch(problem, x, u)
    xo = np.zeros(problem.nx) if x_offset is None else np.asarray(x_offset, dtype=np.float64)
    own = truth is None
    truth = _Truth(problem) if own else truth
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


def _summarize(c: dict, bins: int = 4) -> dict:
    blocks = {
        b: {
            n: {
                "rel_error": _stats(c["rel"][n][b]),
                "abs_error": _stats(c["abs"][n][b]),
                "cosine": _stats(c["cos"][n][b]),
                "ref_norm": _stats(np.linalg.norm(c["J"][PAIRS[n][1]][b], axis=(-2, -1))),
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
            "rel_error": _stats(rel_pred),
            "rmse": float(np.sqrt(np.mean(err**2))),
            "rms_xdot": rms,
            "truth": "the plant's one-step quotient (x_next - x) / dt, what the data holds",
            "rel_error_is": "||f_model - xdot|| / RMS over the set of ||xdot||",
        },
        "distance_from_offset": {
            "bins": table,
            "spearman_A_rel_error": {
                n: _spearman(d, c["rel"][n]["A"]) for n in ("structured", "autodiff", "structured_vs_secant")
            },
        },
    }


# ----------------------------------------------------------------------------- state sets
def _random_set(problem: Problem, dataset, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list]:
    lo, hi = np.array(problem.ocp.x_lower, float), np.array(problem.ocp.x_upper, float)
    notes = []
    p1, p99 = np.percentile(dataset.x, 1, axis=0), np.percentile(dataset.x, 99, axis=0)
    for i in range(problem.nx):
        if not np.isfinite(lo[i]) or not np.isfinite(hi[i]):
            notes.append(f"state {i}: OCP bound infinite, used the dataset's 1st-99th percentile")
        lo[i] = lo[i] if np.isfinite(lo[i]) else p1[i]
        hi[i] = hi[i] if np.isfinite(hi[i]) else p99[i]
    x = rng.uniform(lo, hi, size=(n, problem.nx))
    u = rng.uniform(problem.ocp.u_lower, problem.ocp.u_upper, size=(n, problem.nu))
    return x, u, notes


def _steps_rows(problem: Problem, results_dir: Path, mode: str) -> tuple[Path, list, str | None]:
    """(path, the rows of ``mode``, None) of the latest solve run's steps.csv, or (path, [], why skipped).
    Columns by position (steps.csv names them after the plant's labels): mode, episode, step,
    then the N states and the M controls."""
    path = latest(results_dir, problem.name, "solve") / "steps.csv"
    if problem.plant is None:
        return path, [], "skipped: no plant to run (a model learned from data.source alone)"
    if not path.exists():
        return path, [], f"skipped: {path} does not exist (run `snocp solve` first)"
    nx, nu = problem.nx, problem.nu
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        head = next(reader, [])
        if len(head) < 3 + nx + nu or head[0] != "mode":
            return (
                path,
                [],
                (
                    f"skipped: {path} has {len(head)} columns, expected mode, episode, step, "
                    f"{nx} states and {nu} controls"
                ),
            )
        return path, [r for r in reader if r and r[0] == mode], None


def _closed_loop_set(
    problem: Problem, results_dir: Path, checkpoint: dict, n: int, rng: np.random.Generator, mode: str = "structured"
) -> tuple[np.ndarray | None, np.ndarray | None, list]:
    nx, nu = problem.nx, problem.nu
    path, rows, why = _steps_rows(problem, results_dir, mode)
    if why is not None:
        return None, None, [why]
    if not rows:
        return None, None, [f"skipped: {path} has no rows of mode {mode}"]
    x = np.array([[float(v) for v in r[3 : 3 + nx]] for r in rows])
    u = np.array([[float(v) for v in r[3 + nx : 3 + nx + nu]] for r in rows])
    notes = [f"{len(rows)} {mode}-mode steps in {path}"]
    if len(x) > n:
        idx = np.sort(rng.choice(len(x), n, replace=False))
        x, u = x[idx], u[idx]
        notes.append(f"subsampled to {n}")
    metrics_path = path.with_name("metrics.json")
    try:
        run_hash = json.loads(metrics_path.read_text())["model"]["hash"]
    except (OSError, ValueError, KeyError, TypeError):
        run_hash = None
    if run_hash != checkpoint.get("hash"):
        if _same_weights(results_dir / "cache" / f"model-{run_hash}.pt", checkpoint):
            notes.append(
                f"the run was made with model {run_hash} (per {metrics_path.name}), whose weights are "
                f"identical to the analysed {checkpoint.get('hash')} (only the hash differs)"
            )
        else:
            notes.append(
                f"the run was made with model {run_hash} (per {metrics_path.name}), not the analysed "
                f"{checkpoint.get('hash')}: the states are those another model's controller visited"
            )
    return x, u, notes


def _same_weights(path: Path, checkpoint: dict) -> bool:
    """Whether the cached checkpoint at ``path`` has exactly the weights of ``checkpoint``."""
    if not path.exists():
        return False
    from snocp.model.train import load_checkpoint  # deferred: torch

    try:
        ckpt = load_checkpoint(path)
        other = ckpt["state_dict"]
    except Exception:  # noqa: BLE001 (an unreadable checkpoint is simply not the same)
        return False

    def offset(c: dict) -> tuple:
        return tuple(float(v) for v in (c["model"].get("state_offset") or [0.0] * c["nx"]))

    if ckpt.get("nx") != checkpoint.get("nx") or offset(ckpt) != offset(checkpoint):
        return False
    mine = checkpoint["state_dict"]
    keys = [k for k in mine if not k.endswith("x_offset")]
    return all(
        k in other and tuple(other[k].shape) == tuple(mine[k].shape) and bool((other[k] == mine[k]).all()) for k in keys
    )


# ----------------------------------------------------------------------------- analyze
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
    truth = _Truth(problem)
    try:
        return _analyze(problem, results_dir, art, truth, samples, seed, progress)
    finally:
        truth.close()


def _analyze(problem: Problem, results_dir: Path, art, truth: _Truth, samples: int, seed: int, progress: bool) -> dict:
    dataset = dataset_mod.load(art.data_path)
    xo = np.array(problem.model.state_offset if problem.model.state_offset is not None else [0.0] * problem.nx)
    scale = dataset.x.std(axis=0)
    f_o = truth.field(xo[None], np.zeros((1, problem.nu)))[0]
    typical = float(np.median(np.linalg.norm(dataset.xdot, axis=1)))
    secant_ok = bool(np.linalg.norm(f_o) <= 1e-6 * max(typical, 1e-12))
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(SETS) + 1)]

    sets: dict[str, tuple] = {}
    x, u, notes = _random_set(problem, dataset, samples, rngs[0])
    sets["random"] = (x, u, ["uniform in the OCP's state and control boxes", *notes])
    idx = np.sort(rngs[1].choice(dataset.samples, min(samples, dataset.samples), replace=False))
    sets["data"] = (dataset.x[idx], dataset.u[idx], [f"{len(idx)} of the {dataset.samples} training-set samples"])
    sets["closed_loop"] = _closed_loop_set(problem, results_dir, art.checkpoint, samples, rngs[2])
    extra = _closed_loop_set(problem, results_dir, art.checkpoint, samples, rngs[3], mode="autodiff")
    if extra[0] is not None:  # for contrast: the states the autodiff controller visited
        sets["closed_loop_autodiff"] = extra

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
        out["sets"][name] = {"skipped": False, "notes": notes, **_summarize(c)}
        if name == "data":
            replay = np.abs(c["xdot"] - dataset.xdot[idx])
            out["sets"][name]["replay_max_abs_error"] = float(replay.max())
            err = np.linalg.norm(c["f"] - dataset.xdot[idx], axis=1)
            out["sets"][name]["prediction"]["rmse_vs_dataset_xdot"] = float(np.sqrt(np.mean(err**2)))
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


def _transitions(problem: Problem, results_dir: Path, mode: str = "structured") -> tuple:
    """(x, u, (x_next - x) / dt, notes) of the latest solve run's ``mode`` episodes: the plant's own
    one-step quotients at the states the controller visited (no state setter needed)."""
    nx, nu = problem.nx, problem.nu
    path, rows, why = _steps_rows(problem, results_dir, mode)
    if why is not None:
        return None, None, None, [why]
    x, u, xdot = [], [], []
    for a, b in zip(rows, rows[1:]):  # consecutive steps of one episode
        if a[1] == b[1] and int(b[2]) == int(a[2]) + 1 and all(v != "" for v in a[3 : 3 + nx + nu]):
            xa, xb = np.array(a[3 : 3 + nx], float), np.array(b[3 : 3 + nx], float)
            x.append(xa)
            u.append(np.array(a[3 + nx : 3 + nx + nu], float))
            xdot.append((xb - xa) / problem.env.dt)
    if not x:
        return None, None, None, [f"skipped: {path} has no consecutive {mode}-mode steps"]
    return np.array(x), np.array(u), np.array(xdot), [f"{len(x)} {mode}-mode transitions in {path}"]


def analyze_model_only(
    problem: Problem, results_dir: Path, art, samples: int, seed: int, progress: bool, why: str
) -> dict:
    """The analysis without a truth (``why`` says why there is none): the model's one-step
    prediction against its data and against the latest solve run's transitions, and the learned
    A, B against the model's own Jacobian. Writes ``jacobians.json`` and ``.png`` as :func:`analyze`."""
    dataset = dataset_mod.load(art.data_path)
    rng = np.random.default_rng(seed)
    sets = {}
    idx = np.sort(rng.choice(dataset.samples, min(samples, dataset.samples), replace=False))
    sets["data"] = (
        dataset.x[idx],
        dataset.u[idx],
        dataset.xdot[idx],
        [f"{len(idx)} of the {dataset.samples} training-set samples"],
    )
    x, u, xdot, notes = _transitions(problem, Path(results_dir))
    if x is not None and len(x) > samples:
        keep = np.sort(rng.choice(len(x), samples, replace=False))
        x, u, xdot = x[keep], u[keep], xdot[keep]
        notes.append(f"subsampled to {samples}")
    sets["closed_loop"] = (x, u, xdot, notes)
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
        m = model_derivatives(art.export_dir, x, u)
        err = np.linalg.norm(m["f"] - xdot, axis=1)
        rms = float(np.sqrt(np.mean(np.sum(xdot**2, axis=1))))
        rel_pred = err / rms if rms > 0 else np.full(len(err), np.nan)
        rel = {b: rel_error(S, J) for b, S, J in zip(BLOCKS, m["structured"], m["autodiff"])}
        computed[name] = {"prediction": rel_pred, "rel": rel}
        out["sets"][name] = {
            "skipped": False,
            "notes": notes,
            "count": int(len(x)),
            "prediction": {
                "rel_error": _stats(rel_pred),
                "rmse": float(np.sqrt(np.mean(err**2))),
                "rms_xdot": rms,
                "truth": "the plant's one-step quotient (x_next - x) / dt: the data's xdot, or the "
                "solve run's consecutive states",
                "rel_error_is": "||f_model - xdot|| / RMS over the set of ||xdot||",
            },
            "blocks": {b: {"structured_vs_autodiff": {"rel_error": _stats(rel[b])}} for b in BLOCKS},
        }
    return _write(problem, results_dir, out, computed, _plot_model_only, samples, seed, progress)


def _plot_model_only(computed: dict, problem: Problem, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    names = list(computed)
    panels = (
        (
            axes[0],
            "one-step prediction ||f - xdot|| / rms||xdot||",
            [computed[n]["prediction"] for n in names],
            [SET_LABELS.get(n, n) for n in names],
        ),
        (
            axes[1],
            "learned A, B vs the model's own Jacobian (relative Frobenius)",
            [computed[n]["rel"][b] for n in names for b in BLOCKS],
            [f"{SET_LABELS.get(n, n)}\n{b}" for n in names for b in BLOCKS],
        ),
    )
    for ax, title, data, labels in panels:
        data = [v[np.isfinite(v) & (v > 0)] for v in data]
        data = [v if len(v) else np.array([np.nan]) for v in data]
        if data:
            ax.boxplot(data, whis=(10, 90), showfliers=False)
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_yscale("log")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(
        f"{problem.name}: the model against data only (no true dynamics or state setter for "
        f"{problem.env.id or 'a plant'}); box p25-p75, whiskers p10-p90",
        fontsize=10,
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _finite_json(obj):
    """nan/inf -> None, so the file is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ----------------------------------------------------------------------------- outputs
COLORS = {
    "structured": "tab:red",
    "autodiff": "tab:blue",
    "plant_step": "tab:gray",
    "structured_vs_secant": "tab:orange",
}
MARKERS = {"random": "o", "data": "s", "closed_loop": "^", "closed_loop_autodiff": "v"}


SET_LABELS = {
    "random": "random",
    "data": "data",
    "closed_loop": "closed loop\n(structured)",
    "closed_loop_autodiff": "closed loop\n(autodiff)",
}


def plot(computed: dict, problem: Problem, path: str | Path) -> None:
    """Box plots of the relative error per block x source x set, and A-block error vs distance from x_o."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, 3, figsize=(18, 5.2), gridspec_kw={"width_ratios": [1.15, 1, 1]})
    for ax, block in zip(axes[:2], BLOCKS):
        # B_sec is the true B (control-affine plants), so the B panel has no secant box
        names = (*SOURCES, "plant_step", *(("structured_vs_secant",) if block == "A" else ()))
        pos, data, colors, ticks = [], [], [], []
        for i, (set_name, c) in enumerate(computed.items()):
            base = i * (len(names) + 1)
            ticks.append((base + (len(names) - 1) / 2, f"{SET_LABELS.get(set_name, set_name)}\nn={len(c['x'])}"))
            for j, n in enumerate(names):
                v = c["rel"][n][block]
                v = v[np.isfinite(v) & (v > 0)]
                pos.append(base + j)
                data.append(v if len(v) else np.array([np.nan]))
                colors.append(COLORS[n])
        if data:
            bp = ax.boxplot(data, positions=pos, widths=0.8, whis=(10, 90), showfliers=False, patch_artist=True)
            for patch, col in zip(bp["boxes"], colors):
                patch.set_facecolor(col)
                patch.set_alpha(0.6)
            for med in bp["medians"]:
                med.set_color("black")
        ax.set_yscale("log")
        ax.set_xticks([t[0] for t in ticks], [t[1] for t in ticks], fontsize=8)
        ax.set_ylabel("relative error ||J - J_ref||_F / ||J_ref||_F")
        ax.set_title(f"{block}-block (df/d{'x' if block == 'A' else 'u'}); box p25-p75, whiskers p10-p90", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    labels = {
        "structured": "structured A, B vs true",
        "autodiff": "autodiff vs true",
        "plant_step": "plant one-step quotient vs true (floor)",
        "structured_vs_secant": "structured A vs secant",
    }
    axes[0].legend(
        [plt.Rectangle((0, 0), 1, 1, color=COLORS[n], alpha=0.6) for n in labels],
        labels.values(),
        fontsize=8,
        loc="best",
    )
    ax = axes[2]
    for set_name, c in computed.items():
        for n in ("structured", "autodiff"):
            ax.scatter(c["distance"], c["rel"][n]["A"], s=9, alpha=0.45, color=COLORS[n], marker=MARKERS[set_name])
    handles = [
        Line2D([], [], ls="", marker="o", color=COLORS[n], label=f"{n} A vs true") for n in ("structured", "autodiff")
    ]
    handles += [
        Line2D([], [], ls="", marker=MARKERS[s], color="black", label=SET_LABELS.get(s, s).replace("\n", " "))
        for s in computed
    ]
    ax.legend(handles=handles, fontsize=8, loc="best")
    ax.set_yscale("log")
    ax.set_xlabel("distance from x_o, ||(x - x_o) / sigma||  (sigma: dataset std per entry)")
    ax.set_ylabel("A-block relative error")
    ax.set_title("A-block error vs distance from x_o", fontsize=10)
    ax.grid(alpha=0.3)
    fig.suptitle(
        f"{problem.name}: learned A, B and the network's autodiff Jacobian vs the plant's Jacobian "
        f"(x_o = {[round(v, 3) for v in (problem.model.state_offset or [0.0] * problem.nx)]})"
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "nan"
    return f"{v:.3g}"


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
                _fmt(p["median"]),
                _fmt(p["p90"]),
                _fmt(a["median"]),
                _fmt(a["p90"]),
                _fmt(b["median"]),
                _fmt(b["p90"]),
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


def aligned_rows(head: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(head), line(["-" * w for w in widths]), *[line(r) for r in rows]])


def table(result: dict) -> str:
    """A fixed-width table of the per-set, per-block, per-source figures."""
    if result.get("model_only"):
        return _table_model_only(result)
    out = [
        f"jacobians: {result['problem']} ({result['env']}), model {result['model_hash']}, "
        f"x_o = {[round(v, 4) for v in result['state_offset']]}",
        f"truth: {result['truth']}",
    ]
    head = [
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
                        _fmt(r["median"]),
                        _fmt(r["p10"]),
                        _fmt(r["p90"]),
                        _fmt(c["median"]),
                        _fmt(c["p10"]),
                        _fmt(c["p90"]),
                        _fmt(e["abs_error"]["median"]),
                        _fmt(e["ref_norm"]["median"]),
                    ]
                )
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    left = {0, 2, 3}

    def line(cells):
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    out += [line(head), line(["-" * w for w in widths]), *[line(r) for r in rows]]
    out.append(
        "(reference is the true Jacobian, except: autodiff_vs_plant_step against plant_step, the Jacobian of "
        "the plant's one-step (x_next - x)/dt that the data holds; structured_vs_secant (A only: B_sec is "
        "the true B) "
        "against the secant split through x_o. |ref|: Frobenius norm of the reference)"
    )
    out.append("")
    out.append("A-block relative error (median) by distance from x_o, quartile bins; Spearman rho(distance, error):")
    dhead = ["set", "distance", "n", "structured", "autodiff", "vs secant"]
    drows = []
    for set_name, s in result["sets"].items():
        if s.get("skipped"):
            continue
        d = s["distance_from_offset"]
        for b in d["bins"]:
            drows.append(
                [
                    set_name,
                    f"{b['distance_low']:.2f}-{b['distance_high']:.2f}",
                    str(b["count"]),
                    _fmt(b["structured"]),
                    _fmt(b["autodiff"]),
                    _fmt(b["structured_vs_secant"]),
                ]
            )
        rho = d["spearman_A_rel_error"]
        drows.append(
            [set_name, "rho", "", _fmt(rho["structured"]), _fmt(rho["autodiff"]), _fmt(rho["structured_vs_secant"])]
        )
    dw = [max(len(h), *(len(r[i]) for r in drows)) if drows else len(h) for i, h in enumerate(dhead)]

    def dline(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, dw)))

    out += [dline(dhead), dline(["-" * w for w in dw]), *[dline(r) for r in drows]]
    out.append("")
    for set_name, s in result["sets"].items():
        if s.get("skipped"):
            out.append(f"{set_name}: {'; '.join(s['notes'])}")
            continue
        p = s["prediction"]
        extra = f", replay max |dxdot| {s['replay_max_abs_error']:.2g}" if "replay_max_abs_error" in s else ""
        out.append(
            f"{set_name}: one-step prediction ||f - xdot|| / rms||xdot||: "
            f"median {_fmt(p['rel_error']['median'])} (p90 {_fmt(p['rel_error']['p90'])}); "
            f"rmse {_fmt(p['rmse'])}, rms||xdot|| {_fmt(p['rms_xdot'])}{extra}"
        )
        for note in s["notes"][1:]:
            out.append(f"  note: {note}")
    if not result["secant"]["valid"]:
        out.append(f"secant reference not a valid split: f(x_o, 0) = {result['secant']['f_at_offset']}")
    out.append("")
    out += verdict(result)
    return "\n".join(out)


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


def verdict(result: dict) -> list[str]:
    """Plain-language lines: is the learned model good enough to tune a controller on?"""
    s = result["sets"].get("data")
    if not s or s.get("skipped"):
        return ["verdict: no data set analysed"]
    pred = s["prediction"]["rel_error"]["median"]
    model_only = bool(result.get("model_only"))
    lines = ["verdict (training states, medians):"]
    if model_only:
        lines += _fit_lines(pred)
        cl = result["sets"].get("closed_loop")
        if cl and not cl.get("skipped"):
            # RMS over the set, not the median: a closed loop spends most steps settled at the
            # goal, where any model with x_o there is exact, and the median would hide the swing.
            c = cl["prediction"]["rmse"] / max(cl["prediction"]["rms_xdot"], 1e-300)
            worse = c > max(2 * pred, PREDICTION_GOOD)
            lines.append(
                f"- on the states the structured controller visited the one-step error is {c:.2g} "
                "(RMS over the run's transitions)"
                + (
                    "; the controller goes where the data is thin: collect there (data.start_low/high, "
                    "data.aggregation)"
                    if worse
                    else ", as on the training data"
                )
            )
        else:
            lines.append(
                "- closed loop not checked: "
                + (
                    "no plant to run (data.source alone)"
                    if result["env"] is None
                    else "run `snocp solve` first, then analyze again"
                )
            )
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
    exact = s["blocks"]["A"]["autodiff_vs_plant_step"]["rel_error"]["median"]
    learned = s["blocks"]["A"]["structured"]["rel_error"]["median"]
    lines += _fit_lines(pred)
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
