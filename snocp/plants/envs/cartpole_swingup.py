"""A cart-pole swing-up driven by the cart's acceleration, integrated with RK4.

The pole is a point mass on a massless rod of length ``l = 0.5 m``, hinged on a cart that
moves along a straight track. ``l`` is gymnasium CartPole's ``length`` (there the pole's
half-length) used here as the pendulum length. The control is the cart's acceleration u
itself, commanded directly, so neither the cart's nor the pole's mass appears. The bob sits at
(x + l sin(theta), -l cos(theta)): theta = 0 hangs straight down, theta = pi is upright, and from
hanging a positive u swings the pole toward negative theta. The continuous-time vector field
``dynamics`` is

    x_ddot     = u,
    theta_ddot = -(u cos(theta) + g sin(theta)) / l,    g = 9.8 m/s^2,

so hanging down (theta = 0) and upright (theta = pi) with u = 0 are the two equilibria, the
first stable (natural frequency sqrt(g / l) = 4.43 rad/s) and the second unstable.

Observation: (x, x_dot, theta, theta_dot), theta not wrapped. Action: the cart
acceleration u in ``[-max_accel, max_accel]`` (default 10 m/s^2, which swings the pole up
from rest in about 1.5 s using about 1 m of track). One env step lasts ``dt`` seconds
(default 0.02, gymnasium CartPole's ``tau``) with u held constant, split into ``substeps``
classical RK4 steps. An episode terminates when the cart leaves the track
(|x| > ``x_threshold`` = 2.4 m, as in CartPole) or on a safety violation (|x_dot| above
``max_cart_speed``, |theta_dot| above ``max_speed``, or |theta| above ``max_angle`` = 2 pi,
a full turn: random-control data would otherwise spin the pole to tens of radians). The env
never truncates: ``gymnasium.make`` adds the TimeLimit (500 steps unless ``max_episode_steps``).
``casadi_vector_field`` is the same vector field in CasADi symbols (the plant's true dynamics,
with RK4 as its integrator, for the ``oracle`` mode and ``snocp analyze``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from snocp.plants.plant import Plant, check_positive, rk4_floats

GRAVITY = 9.8  # m/s^2, gymnasium CartPole's gravity
LENGTH = 0.5  # m, gymnasium CartPole's pole half-length, used as the pendulum length
DT = 0.02  # s, gymnasium CartPole's tau
SUBSTEPS = 4  # RK4 steps per env step
MAX_ACCEL = 10.0  # m/s^2, the action box
X_THRESHOLD = 2.4  # m, track half-length (terminates), as in CartPole
MAX_CART_SPEED = 10.0  # m/s, safety limit on |x_dot| (terminates)
MAX_SPEED = 15.0  # rad/s, safety limit on |theta_dot| (terminates)
MAX_ANGLE = 2 * np.pi  # rad, safety limit on |theta|: a pole that spins a full turn has failed
START_NOISE = 0.05  # default start: hanging at rest, each entry uniform in +-START_NOISE


def vector_field(x, a, g: float = GRAVITY, l: float = LENGTH, sin=math.sin, cos=math.cos) -> tuple:
    """The equations of the module docstring, entry by entry: xdot as a 4-tuple from the state's
    entries ``x`` and the cart acceleration ``a``, in whatever arithmetic ``sin`` and ``cos``
    belong to: Python floats (the env's step), numpy arrays (``dynamics``), CasADi symbols
    (``casadi_vector_field``)."""
    return x[1], a, x[3], -(a * cos(x[2]) + g * sin(x[2])) / l


def dynamics(x, u, g: float = GRAVITY, l: float = LENGTH) -> np.ndarray:
    """The continuous-time vector field xdot = f(x, u); broadcasts over leading dimensions.

    ``x`` has shape (..., 4) as (x, x_dot, theta, theta_dot) and ``u`` shape (..., 1) (or a
    scalar): the cart acceleration.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    a = u[..., 0] if u.ndim else u
    xdot = vector_field([x[..., i] for i in range(4)], a, g, l, np.sin, np.cos)
    return np.stack(np.broadcast_arrays(*xdot), axis=-1)


class CartPoleSwingUpEnv(gym.Env):
    """gymnasium.Env of the acceleration-driven cart-pole swing-up; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        dt: float = DT,
        substeps: int = SUBSTEPS,
        max_accel: float = MAX_ACCEL,
        x_threshold: float = X_THRESHOLD,
        max_cart_speed: float = MAX_CART_SPEED,
        max_speed: float = MAX_SPEED,
        max_angle: float = MAX_ANGLE,
        start_low: list | None = None,
        start_high: list | None = None,
    ):
        check_positive(
            dt=dt,
            substeps=substeps,
            max_accel=max_accel,
            x_threshold=x_threshold,
            max_cart_speed=max_cart_speed,
            max_speed=max_speed,
            max_angle=max_angle,
        )
        self.dt, self.substeps = float(dt), int(substeps)
        self.max_accel, self.x_threshold = float(max_accel), float(x_threshold)
        self.max_cart_speed, self.max_speed = float(max_cart_speed), float(max_speed)
        self.max_angle = float(max_angle)
        self.start_low = np.array(start_low if start_low is not None else [-START_NOISE] * 4, dtype=np.float64)
        self.start_high = np.array(start_high if start_high is not None else [START_NOISE] * 4, dtype=np.float64)
        # Twice the termination limits (as gymnasium CartPole does) so that the observation
        # that ends an episode usually still lies inside; theta is not wrapped, so unbounded.
        big = np.finfo(np.float32).max
        high = np.array([2 * self.x_threshold, 2 * self.max_cart_speed, big, 2 * self.max_speed], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.max_accel, self.max_accel, shape=(1,), dtype=np.float32)
        self._x = np.zeros(4, dtype=np.float64)
        self._steps = 0

    # -- state access -------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """The full simulator state in float64 (the observation is its float32 copy)."""
        return self._x.copy()

    def _obs(self) -> np.ndarray:
        # Clipping only matters for a terminal state more than twice past a limit.
        return np.clip(self._x, self.observation_space.low, self.observation_space.high).astype(np.float32)

    # -- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            self._x = np.asarray(options["state"], dtype=np.float64).reshape(4).copy()
        else:
            self._x = self.np_random.uniform(self.start_low, self.start_high)
        self._steps = 0
        return self._obs(), {}

    def step(self, action):
        a = min(max(float(np.asarray(action, dtype=np.float64).reshape(1)[0]), -self.max_accel), self.max_accel)
        x = self._x = np.array(rk4_floats(vector_field, self._x.tolist(), a, self.dt, self.substeps))
        self._steps += 1
        off_track = bool(abs(x[0]) > self.x_threshold)
        unsafe = bool(abs(x[1]) > self.max_cart_speed or abs(x[3]) > self.max_speed or abs(x[2]) > self.max_angle)
        terminated = off_track or unsafe
        reward = -float(np.cos(x[2])) - 0.01 * float(x[0] ** 2)  # nominal; the OCP carries the real task cost
        return self._obs(), reward, terminated, False, {"unsafe": unsafe, "off_track": off_track}


def casadi_vector_field(x, u):
    """``dynamics`` in CasADi symbols: (x, x_dot, theta, theta_dot), u -> xdot."""
    import casadi as ca

    return ca.vertcat(*vector_field([x[i] for i in range(4)], u[0], sin=ca.sin, cos=ca.cos))


PLANT = Plant(
    id="snocp/CartPoleSwingUp-v0",
    entry_point=f"{__name__}:CartPoleSwingUpEnv",
    dt_kwarg="dt",
    state_labels=("x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]"),
    control_labels=("cart acceleration [m/s^2]",),
    state_setter=True,
    vector_field=casadi_vector_field,
    integrator="rk4",
    substeps_kwarg="substeps",
    max_episode_steps=500,
)
