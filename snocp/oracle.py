"""The plants' true dynamics as CasADi functions, for the ``oracle`` mode.

The oracle runs the same OCP and MPC as the learned modes on the plant's equations: the
upper bound of what a learned model could give. Like the learned model, which is fitted to
``(x_next - x) / dt``, the oracle's "xdot" is the plant's own one-step map divided by dt, so
that the OCP's explicit Euler step reproduces the plant's step exactly: RK4 substeps for the
cart-pole, PyBullet's semi-implicit Euler substeps for the arm, gymnasium's update for the
mountain car (up to its clipping). (Euler on the continuous vector field instead is a worse
model than the learned one: measured 3/10 on the cart-pole swing-up.)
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


def _rk4(fn, x, u, h, substeps):
    x0 = x
    for _ in range(substeps):
        k1 = fn(x, u)
        k2 = fn(x + h / 2 * k1, u)
        k3 = fn(x + h / 2 * k2, u)
        k4 = fn(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x - x0


def _semi_implicit_euler(fn, x, u, h, substeps):
    """PyBullet's integrator: velocities first, then positions with the new velocities."""
    x0 = x
    for _ in range(substeps):
        a = fn(x, u)
        v = ca.vertcat(x[1] + h * a[1], x[3] + h * a[3])
        x = ca.vertcat(x[0] + h * v[0], v[0], x[2] + h * v[1], v[1])
    return x - x0


# env id -> (vector field, nx, nu, one-step integrator or None, default substeps)
TRUE_DYNAMICS = {"snocp/TwoLinkArm-v0": (_arm, 4, 2, _semi_implicit_euler, 5),
                 "snocp/CartPoleSwingUp-v0": (_cartpole, 4, 1, _rk4, cp.SUBSTEPS),
                 "MountainCarContinuous-v0": (_mountain_car, 2, 1, None, 1)}


def has_oracle(env_id: str) -> bool:
    return env_id in TRUE_DYNAMICS


def true_dynamics(env_id: str, dt: float | None = None, substeps: int | None = None) -> ca.Function:
    """(x, u) -> xdot of the plant. Without ``dt``: the continuous vector field; with it: the
    plant's one-step map over dt (with ``substeps``) divided by dt. Exact CasADi derivatives."""
    fn, nx, nu, step, default_substeps = TRUE_DYNAMICS[env_id]
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    if dt is None or step is None:
        y = fn(x, u)
    else:
        n = substeps or default_substeps
        y = step(fn, x, u, dt / n, n) / dt
    return ca.Function("f_true", [x, u], [y], ["x", "u"], ["xdot"])
