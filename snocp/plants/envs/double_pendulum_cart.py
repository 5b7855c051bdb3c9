"""A double inverted pendulum on a cart, driven by the cart's acceleration, integrated with RK4:
an unstable, underactuated plant (two joints, one control) whose random-control
rollouts fall within a few tenths of a second.

Two point masses ``m1``, ``m2`` sit at the ends of massless rods of lengths ``l1``, ``l2``; the
first rod is hinged on the cart, the second on the first mass. The angles theta1, theta2 are
absolute, measured from upright (0 = straight up, positive toward +x), so the masses sit at

    p1 = (x + l1 sin(theta1), l1 cos(theta1)),    p2 = p1 + (l2 sin(theta2), l2 cos(theta2)).

The control is the cart's acceleration u, commanded directly (as in snocp/CartPoleSwingUp-v0), so
the cart's mass does not appear. With d = theta1 - theta2, Lagrange's equations give ``dynamics``:

    x_ddot = u,
    (m1 + m2) l1 theta1_ddot + m2 l2 cos(d) theta2_ddot
        = (m1 + m2) (g sin(theta1) - u cos(theta1)) - m2 l2 sin(d) theta2_dot^2 - c theta1_dot,
    l1 cos(d) theta1_ddot + l2 theta2_ddot
        = g sin(theta2) - u cos(theta2) + l1 sin(d) theta1_dot^2 - c (theta2_dot - theta1_dot) / m2,

with c the viscous friction of each hinge (N m s / rad, per unit length squared). The matrix of
the accelerations has determinant l1 l2 (m1 + m2 sin(d)^2) > 0, so it always solves. Upright
at rest (theta1 = theta2 = 0, u = 0) is an equilibrium, unstable: with the defaults its
linearisation has a real eigenvalue of about 8.1 / s (the falling mode doubles in 0.09 s).

Observation: (x, theta1, theta2, x_dot, theta1_dot, theta2_dot), angles not wrapped. Action: the
cart acceleration u in ``[-max_accel, max_accel]``. One env step lasts ``dt`` seconds with u held
constant, split into ``substeps`` classical RK4 steps. An episode terminates when either rod
tips more than ``max_angle`` from upright (the pendulum has fallen), the cart leaves the track
(|x| > ``x_threshold``), or on a safety limit on the speeds. The env never truncates:
``gymnasium.make`` adds the TimeLimit (500 steps unless ``max_episode_steps``).
``casadi_vector_field`` is the same vector field in CasADi symbols (the plant's true dynamics,
for the ``oracle`` mode and ``snocp analyze``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from snocp.plants.plant import Plant, check_positive, rk4_floats

GRAVITY = 9.81  # m/s^2
MASS_1 = 1.0  # kg, the lower mass (only the ratio m2 / m1 matters under an acceleration input)
MASS_2 = 1.0  # kg, the upper mass
LENGTH_1 = 0.5  # m, the lower rod
LENGTH_2 = 0.5  # m, the upper rod
FRICTION = 0.01  # N m s / rad per (kg m^2), each hinge's viscous friction
DT = 0.02  # s per env step
SUBSTEPS = 4  # RK4 steps per env step
MAX_ACCEL = 20.0  # m/s^2, the action box
X_THRESHOLD = 2.4  # m, track half-length (terminates)
MAX_ANGLE = 0.6  # rad, either rod this far from upright has fallen (terminates)
MAX_CART_SPEED = 10.0  # m/s, safety limit on |x_dot| (terminates)
MAX_SPEED = 20.0  # rad/s, safety limit on |theta_dot| (terminates)
START_NOISE = 0.05  # default start: upright at rest, each entry uniform in +-START_NOISE
PARAMETERS = ("m1", "m2", "l1", "l2", "friction")


def vector_field(x, a, p: dict, sin=math.sin, cos=math.cos) -> tuple:
    """The equations of the module docstring, entry by entry: xdot as a 6-tuple from the state's
    entries ``x`` (any sequence of 6), the cart acceleration ``a`` and the parameters ``p`` (the
    keys of ``PARAMETERS``; ``g`` if not ``GRAVITY``), in whatever arithmetic ``sin`` and ``cos``
    belong to: Python floats (the env's step), numpy arrays (``dynamics``), CasADi symbols
    (``casadi_vector_field``)."""
    m1, m2, l1, l2, c, g = p["m1"], p["m2"], p["l1"], p["l2"], p["friction"], p.get("g", GRAVITY)
    t1, t2, v, w1, w2 = x[1], x[2], x[3], x[4], x[5]
    d = t1 - t2
    m11, m12 = (m1 + m2) * l1, m2 * l2 * cos(d)
    m21, m22 = l1 * cos(d), l2
    r1 = (m1 + m2) * (g * sin(t1) - a * cos(t1)) - m2 * l2 * sin(d) * (w2 * w2) - c * w1
    r2 = g * sin(t2) - a * cos(t2) + l1 * sin(d) * (w1 * w1) - c * (w2 - w1) / m2
    det = m11 * m22 - m12 * m21
    return v, w1, w2, a, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m21 * r1) / det


def dynamics(x, u, m1=MASS_1, m2=MASS_2, l1=LENGTH_1, l2=LENGTH_2, friction=FRICTION, g=GRAVITY) -> np.ndarray:
    """The continuous-time vector field xdot = f(x, u); broadcasts over leading dimensions.

    ``x`` has shape (..., 6) as (x, theta1, theta2, x_dot, theta1_dot, theta2_dot), ``u`` shape
    (..., 1) (or a scalar): the cart acceleration.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    a = u[..., 0] if u.ndim else u
    p = dict(m1=m1, m2=m2, l1=l1, l2=l2, friction=friction, g=g)
    xdot = vector_field([x[..., i] for i in range(6)], a, p, np.sin, np.cos)
    return np.stack(np.broadcast_arrays(*xdot), axis=-1)


class DoublePendulumCartEnv(gym.Env):
    """gymnasium.Env of the acceleration-driven double inverted pendulum; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        dt: float = DT,
        substeps: int = SUBSTEPS,
        m1: float = MASS_1,
        m2: float = MASS_2,
        l1: float = LENGTH_1,
        l2: float = LENGTH_2,
        friction: float = FRICTION,
        max_accel: float = MAX_ACCEL,
        x_threshold: float = X_THRESHOLD,
        max_angle: float = MAX_ANGLE,
        max_cart_speed: float = MAX_CART_SPEED,
        max_speed: float = MAX_SPEED,
        start_low: list | None = None,
        start_high: list | None = None,
    ):
        check_positive(
            dt=dt,
            substeps=substeps,
            m1=m1,
            m2=m2,
            l1=l1,
            l2=l2,
            max_accel=max_accel,
            x_threshold=x_threshold,
            max_angle=max_angle,
            max_cart_speed=max_cart_speed,
            max_speed=max_speed,
        )
        if friction < 0:
            raise ValueError(f"friction: expected a number >= 0, got {friction}")
        self.dt, self.substeps = float(dt), int(substeps)
        self.params = dict(m1=float(m1), m2=float(m2), l1=float(l1), l2=float(l2), friction=float(friction))
        self.max_accel, self.x_threshold, self.max_angle = float(max_accel), float(x_threshold), float(max_angle)
        self.max_cart_speed, self.max_speed = float(max_cart_speed), float(max_speed)
        self.start_low = np.array(start_low if start_low is not None else [-START_NOISE] * 6, dtype=np.float64)
        self.start_high = np.array(start_high if start_high is not None else [START_NOISE] * 6, dtype=np.float64)
        big = np.finfo(np.float32).max
        high = np.array(
            [2 * self.x_threshold, big, big, 2 * self.max_cart_speed, 2 * self.max_speed, 2 * self.max_speed],
            dtype=np.float32,
        )
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.max_accel, self.max_accel, shape=(1,), dtype=np.float32)
        self._x = np.zeros(6, dtype=np.float64)

    def _field(self, x: list, a: float) -> tuple:
        return vector_field(x, a, self.params)

    @property
    def state(self) -> np.ndarray:
        """The full simulator state in float64 (the observation is its float32 copy)."""
        return self._x.copy()

    def _obs(self) -> np.ndarray:
        return np.clip(self._x, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            self._x = np.asarray(options["state"], dtype=np.float64).reshape(6).copy()
        else:
            self._x = self.np_random.uniform(self.start_low, self.start_high)
        return self._obs(), {}

    def step(self, action):
        a = min(max(float(np.asarray(action, dtype=np.float64).reshape(1)[0]), -self.max_accel), self.max_accel)
        x = self._x = np.array(rk4_floats(self._field, self._x.tolist(), a, self.dt, self.substeps))
        fallen = bool(max(abs(x[1]), abs(x[2])) > self.max_angle)
        off_track = bool(abs(x[0]) > self.x_threshold)
        unsafe = bool(abs(x[3]) > self.max_cart_speed or max(abs(x[4]), abs(x[5])) > self.max_speed)
        terminated = fallen or off_track or unsafe
        reward = 1.0 - 0.01 * float(x[0] ** 2)  # nominal (alive bonus); the OCP carries the real task cost
        return self._obs(), reward, terminated, False, {"fallen": fallen, "off_track": off_track, "unsafe": unsafe}


def casadi_vector_field(x, u, kwargs: dict):
    """``vector_field`` in CasADi symbols, with the env's mass, length and friction kwargs."""
    import casadi as ca

    p = {"m1": MASS_1, "m2": MASS_2, "l1": LENGTH_1, "l2": LENGTH_2, "friction": FRICTION}
    p.update({k: float(v) for k, v in kwargs.items() if k in PARAMETERS})
    return ca.vertcat(*vector_field([x[i] for i in range(6)], u[0], p, ca.sin, ca.cos))


PLANT = Plant(
    id="snocp/DoublePendulumCart-v0",
    entry_point=f"{__name__}:DoublePendulumCartEnv",
    dt_kwarg="dt",
    state_labels=(
        "x [m]",
        "theta1 [rad]",
        "theta2 [rad]",
        "x_dot [m/s]",
        "theta1_dot [rad/s]",
        "theta2_dot [rad/s]",
    ),
    control_labels=("cart acceleration [m/s^2]",),
    state_setter=True,
    vector_field=casadi_vector_field,
    integrator="rk4",
    substeps_kwarg="substeps",
    max_episode_steps=500,
)
