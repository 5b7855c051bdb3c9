"""The plants' true continuous-time dynamics as CasADi functions, for the ``oracle`` mode.

The oracle runs the same OCP and MPC as the learned modes on these equations: the upper bound
of what the learned model could give. Each is the vector field whose explicit Euler step at
the env's dt reproduces the plant (mountain car: exactly, up to its clipping).
"""
from __future__ import annotations

import casadi as ca

from snocp.envs import cartpole_swingup as cp

# The arm's constants, from snocp/envs/assets/two_link_arm.urdf (uniform rods).
ARM_MASS, ARM_LENGTH = 1.0, 0.5
MOUNTAIN_CAR_POWER, MOUNTAIN_CAR_GRAVITY = 0.0015, 0.0025   # gymnasium's MountainCarContinuous-v0


def _arm(x: ca.MX, u: ca.MX) -> ca.MX:
    m, l = ARM_MASS, ARM_LENGTH
    lc, inertia = l / 2, m * l**2 / 12
    q2, q1d, q2d = x[2], x[1], x[3]
    m11 = 2 * inertia + m * lc**2 + m * (l**2 + lc**2 + 2 * l * lc * ca.cos(q2))
    m12 = inertia + m * (lc**2 + l * lc * ca.cos(q2))
    m22 = inertia + m * lc**2
    h = m * l * lc * ca.sin(q2)
    b1, b2 = -h * (2 * q1d * q2d + q2d**2), h * q1d**2          # Coriolis and centrifugal torques
    r1, r2 = u[0] - b1, u[1] - b2
    det = m11 * m22 - m12**2
    return ca.vertcat(q1d, (m22 * r1 - m12 * r2) / det, q2d, (m11 * r2 - m12 * r1) / det)


def _cartpole(x: ca.MX, u: ca.MX) -> ca.MX:
    return ca.vertcat(x[1], u[0], x[3], -(u[0] * ca.cos(x[2]) + cp.GRAVITY * ca.sin(x[2])) / cp.LENGTH)


def _mountain_car(x: ca.MX, u: ca.MX) -> ca.MX:
    dv = MOUNTAIN_CAR_POWER * u[0] - MOUNTAIN_CAR_GRAVITY * ca.cos(3 * x[0])
    return ca.vertcat(x[1] + dv, dv)          # x' = x + v', v' = v + dv, with dt = 1


TRUE_DYNAMICS = {"snocp/TwoLinkArm-v0": (_arm, 4, 2), "snocp/CartPoleSwingUp-v0": (_cartpole, 4, 1),
                 "MountainCarContinuous-v0": (_mountain_car, 2, 1)}


def has_oracle(env_id: str) -> bool:
    return env_id in TRUE_DYNAMICS


def true_dynamics(env_id: str) -> ca.Function:
    """(x, u) -> xdot of the plant, with CasADi's exact derivatives."""
    fn, nx, nu = TRUE_DYNAMICS[env_id]
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    return ca.Function("f_true", [x, u], [fn(x, u)], ["x", "u"], ["xdot"])
