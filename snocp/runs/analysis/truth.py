"""The reference derivatives of the analysis: the plant's true Jacobians where it has true dynamics
(``Plant.vector_field``), else central finite differences of one simulator step through its state
setter; the plant's one-step quotient (x_next - x) / dt and the secant split through x_o.
:class:`Truth` bundles them for :func:`snocp.runs.analysis.comparison.compare`."""

from __future__ import annotations

import inspect

import casadi as ca
import numpy as np

from snocp.control.factory import has_oracle, true_dynamics
from snocp.data import collect as data_mod
from snocp.model.export import offset_error
from snocp.plants.constructor import env_constructor
from snocp.problem import ConfigError, Problem
from snocp.runs.analysis.batch import as_batch, jacobian_function, mapped

FD_STEP = 1e-6  # central finite-difference step of the simulator's plant step (a float64 state)
FD_STEP_FLOAT32 = 1e-3  # the same where the simulator's state is only float32 (its observation)
SECANT_NODES = 8  # Gauss-Legendre nodes of the secant integral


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


def _dynamics(problem: Problem, dt: float | None = None) -> ca.Function:
    if not has_oracle(problem):
        raise ValueError(
            f"{problem.path}: no true dynamics for {problem.env.id} "
            "(register a snocp.Plant with a vector_field, see docs/own-system.md)"
        )
    return true_dynamics(problem, dt)


def true_vector_field(problem: Problem, x, u) -> np.ndarray:
    """The plant's continuous-time f(x, u) (its ``Plant.vector_field``), (S, N) at x (S, N), u (S, M)."""
    x, u, single = as_batch(problem, x, u)
    out = mapped(_dynamics(problem), x, u)[0][:, :, 0]
    return out[0] if single else out


def true_jacobians(problem: Problem, x, u) -> tuple[np.ndarray, np.ndarray]:
    """The plant's true df/dx (S, N, N) and df/du (S, N, M) at states x (S, N), controls u (S, M).

    ``casadi.jacobian`` of the continuous-time vector field (``snocp.control.factory.true_dynamics``), for any
    plant with true dynamics; 1-D x and u give (N, N) and (N, M).
    """
    x, u, single = as_batch(problem, x, u)
    A, B, _ = mapped(jacobian_function(_dynamics(problem), problem.nx, problem.nu), x, u)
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
    x, u, single = as_batch(problem, x, u)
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
    x, u, single = as_batch(problem, x, u)
    if has_oracle(problem):
        f = true_dynamics(problem, problem.env.dt)
        A, B, g = mapped(jacobian_function(f, problem.nx, problem.nu), x, u)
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


class Truth:
    """The reference derivatives of :func:`snocp.runs.analysis.comparison.compare`: the true
    dynamics where the plant has them, else the simulator's finite-difference plant step (which
    then is the truth as well)."""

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
