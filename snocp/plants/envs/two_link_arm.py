"""A planar two-link arm simulated in PyBullet (DIRECT mode), driven by joint torques.

The arm moves in the horizontal plane (joint axes along z), so gravity does not act on the
joints. Each link is a uniform rod of length ``l = 0.5 m`` and mass ``m = 1 kg``
(``assets/two_link_arm.urdf``). With q = (theta1, theta2) and tau the joint torques, the
simulator integrates

    M(q) qdd + C(q, qd) qd = tau,
    M11 = 2 I + m lc^2 + m (l^2 + lc^2 + 2 l lc cos theta2),  M12 = I + m (lc^2 + l lc cos theta2),
    M22 = I + m lc^2,  with lc = l / 2 and I = m l^2 / 12,

and the Coriolis/centrifugal terms C from the same link geometry. PyBullet's default velocity
motors are switched off (VELOCITY_CONTROL with force 0) so that TORQUE_CONTROL acts alone,
and the default link damping is set to zero.

Observation: (theta1, theta1_dot, theta2, theta2_dot). Action: the two joint torques in
``[-max_torque, max_torque]``. One env step lasts ``dt`` seconds, split into ``substeps``
physics steps; the torque is re-applied before each of them, because PyBullet clears
TORQUE_CONTROL forces after every physics step. An episode terminates on a safety violation (a joint speed above
``max_speed`` or a joint angle beyond ``max_angle``); the env never truncates (``gymnasium.make``
adds the TimeLimit, 500 steps unless ``max_episode_steps``). ``casadi_vector_field`` is the
equation above in CasADi symbols, the true dynamics for the ``oracle`` mode and ``snocp analyze``;
PyBullet integrates it by semi-implicit Euler over the substeps.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from snocp.plants.envs import pybullet as pb  # imported when the first env is made
from snocp.plants.plant import Plant, check_positive

URDF = Path(__file__).with_name("assets") / "two_link_arm.urdf"
LINK_MASS, LINK_LENGTH = 1.0, 0.5  # kg, m: the uniform rods of the URDF
JOINTS = (0, 1)


class TwoLinkArmEnv(gym.Env):
    """gymnasium.Env of the PyBullet two-link arm; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        dt: float = 0.05,
        substeps: int = 5,
        max_torque: float = 1.5,
        max_speed: float = 10.0,
        max_angle: float = 3.0,
        start_low: list | None = None,
        start_high: list | None = None,
    ):
        check_positive(dt=dt, substeps=substeps, max_torque=max_torque, max_speed=max_speed, max_angle=max_angle)
        self.dt, self.substeps = float(dt), int(substeps)
        self.max_torque, self.max_speed, self.max_angle = float(max_torque), float(max_speed), float(max_angle)
        self.start_low = np.array(start_low if start_low is not None else [-1.0, -0.5, -1.0, -0.5], dtype=np.float64)
        self.start_high = np.array(start_high if start_high is not None else [1.0, 0.5, 1.0, 0.5], dtype=np.float64)
        high = np.array([max_angle, max_speed, max_angle, max_speed], dtype=np.float32) * 1.5
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.max_torque, self.max_torque, shape=(2,), dtype=np.float32)
        self._client = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=self._client)
        pb.setTimeStep(self.dt / self.substeps, physicsClientId=self._client)
        self._robot = pb.loadURDF(
            str(URDF), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self._client
        )
        for j in JOINTS:
            pb.changeDynamics(self._robot, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=self._client)
        pb.setJointMotorControlArray(
            self._robot, JOINTS, pb.VELOCITY_CONTROL, forces=[0.0, 0.0], physicsClientId=self._client
        )
        self._steps = 0

    # -- state access -------------------------------------------------------------------
    def _state(self) -> np.ndarray:
        (q1, v1, _, _), (q2, v2, _, _) = pb.getJointStates(self._robot, JOINTS, physicsClientId=self._client)
        return np.array([q1, v1, q2, v2], dtype=np.float64)

    def _set_state(self, x: np.ndarray) -> None:
        for j, (q, v) in zip(JOINTS, ((x[0], x[1]), (x[2], x[3]))):
            pb.resetJointState(self._robot, j, float(q), float(v), physicsClientId=self._client)

    @property
    def state(self) -> np.ndarray:
        """The full simulator state in float64 (the observation is its float32 copy)."""
        return self._state()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """PyBullet's joint-space mass matrix M(q) (for checks and true Jacobians)."""
        return np.array(pb.calculateMassMatrix(self._robot, [float(v) for v in q], physicsClientId=self._client))

    def bias_torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Coriolis, centrifugal and gravity torques b(q, qd): qdd = M^-1 (tau - b)."""
        return np.array(
            pb.calculateInverseDynamics(
                self._robot, [float(v) for v in q], [float(v) for v in qd], [0.0, 0.0], physicsClientId=self._client
            )
        )

    # -- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            x = np.asarray(options["state"], dtype=np.float64).reshape(4)
        else:
            x = self.np_random.uniform(self.start_low, self.start_high)
        self._set_state(x)
        self._steps = 0
        return self._state().astype(np.float32), {}

    def step(self, action):
        tau = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -self.max_torque, self.max_torque)
        for _ in range(self.substeps):  # PyBullet clears applied torques after every physics step
            pb.setJointMotorControlArray(
                self._robot, JOINTS, pb.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=self._client
            )
            pb.stepSimulation(physicsClientId=self._client)
        self._steps += 1
        x = self._state()
        unsafe = bool(np.any(np.abs(x[[1, 3]]) > self.max_speed) or np.any(np.abs(x[[0, 2]]) > self.max_angle))
        reward = -float(x[0] ** 2 + x[2] ** 2)  # nominal; the OCP carries the real task cost
        return (
            np.clip(x, self.observation_space.low, self.observation_space.high).astype(np.float32),
            reward,
            unsafe,
            False,
            {"unsafe": unsafe},
        )

    def close(self):
        if self._client is not None and pb.isConnected(self._client):
            pb.disconnect(self._client)
        self._client = None


def casadi_vector_field(x, u):
    """M(q) qdd + C(q, qd) qd = tau in CasADi symbols: (theta1, theta1_dot, theta2, theta2_dot), tau -> xdot."""
    import casadi as ca

    m, l = LINK_MASS, LINK_LENGTH
    lc, inertia = l / 2, m * l**2 / 12
    q2, q1d, q2d = x[2], x[1], x[3]
    m11 = 2 * inertia + m * lc**2 + m * (l**2 + lc**2 + 2 * l * lc * ca.cos(q2))
    m12 = inertia + m * (lc**2 + l * lc * ca.cos(q2))
    m22 = inertia + m * lc**2
    h = m * l * lc * ca.sin(q2)
    b1, b2 = -h * (2 * q1d * q2d + q2d**2), h * q1d**2  # Coriolis and centrifugal torques
    r1, r2 = u[0] - b1, u[1] - b2
    det = m11 * m22 - m12**2
    return ca.vertcat(q1d, (m22 * r1 - m12 * r2) / det, q2d, (m11 * r2 - m12 * r1) / det)


PLANT = Plant(
    id="snocp/TwoLinkArm-v0",
    entry_point=f"{__name__}:TwoLinkArmEnv",
    dt_kwarg="dt",
    state_labels=("theta1 [rad]", "theta1_dot [rad/s]", "theta2 [rad]", "theta2_dot [rad/s]"),
    control_labels=("tau1 [N m]", "tau2 [N m]"),
    state_setter=True,
    vector_field=casadi_vector_field,
    integrator="semi_implicit_euler",
    substeps_kwarg="substeps",
    max_episode_steps=500,
)
