"""A user's own plant, outside snocp: a pendulum on a torque-limited motor.

Description: a point mass m on a massless rod of length l, hinged at a motor with viscous
friction b. theta = 0 hangs straight down, theta = pi is upright. The motor's torque limit is
below m g l, so the pendulum cannot be lifted straight up: it has to be swung up.

    theta_ddot = -(g / l) sin(theta) - b theta_dot / (m l^2) + u / (m l^2)

Observation (the state): (theta [rad], theta_dot [rad/s]); action: the torque u in
[-max_torque, max_torque]. The env integrates with 4 RK4 substeps per step of DT = 0.05 s, a fixed
step that it declares as ``self.dt`` (snocp reads it). ``reset(options={"state": x})`` starts it
in x (the state-setter protocol). The episode never ends by itself; gymnasium's TimeLimit does.

Importing this file registers the gymnasium id and its snocp Plant: that is all snocp needs.
"""

from __future__ import annotations

import casadi as ca
import gymnasium as gym
import numpy as np

import snocp

GRAVITY, LENGTH, MASS, FRICTION = 9.81, 1.0, 1.0, 0.1
DT, SUBSTEPS = 0.05, 4


def vector_field(x, u):
    """xdot = f(x, u) for numpy arrays or CasADi symbols."""
    sin = ca.sin if isinstance(x, (ca.MX, ca.SX)) else np.sin
    inertia = MASS * LENGTH**2
    thdd = -(GRAVITY / LENGTH) * sin(x[0]) - FRICTION * x[1] / inertia + u[0] / inertia
    return ca.vertcat(x[1], thdd) if isinstance(x, (ca.MX, ca.SX)) else np.array([x[1], thdd])


class TorquePendulumEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, max_torque: float = 3.0):
        self.dt = DT
        self.max_torque = float(max_torque)
        self.action_space = gym.spaces.Box(-self.max_torque, self.max_torque, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.state = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            self.state = np.asarray(options["state"], dtype=np.float64).reshape(2).copy()
        else:
            self.state = self.np_random.uniform([-0.1, -0.1], [0.1, 0.1])
        return self.state.astype(np.float32), {}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(1), -self.max_torque, self.max_torque)
        h, x = self.dt / SUBSTEPS, self.state
        for _ in range(SUBSTEPS):
            k1 = vector_field(x, u)
            k2 = vector_field(x + h / 2 * k1, u)
            k3 = vector_field(x + h / 2 * k2, u)
            k4 = vector_field(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.state = x
        reward = -float((1 + np.cos(x[0])) + 0.01 * u[0] ** 2)
        return x.astype(np.float32), reward, False, False, {}


snocp.register_plant(
    snocp.Plant(
        id="examples/TorquePendulum-v0",
        entry_point=TorquePendulumEnv,
        max_episode_steps=500,
        state_labels=("theta [rad]", "theta_dot [rad/s]"),
        control_labels=("torque [N m]",),
        state_setter=True,
        vector_field=vector_field,
        integrator="rk4",
        substeps=SUBSTEPS,
    )
)
