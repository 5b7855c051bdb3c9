"""A planar chain of N links in PyBullet (DIRECT mode), driven by joint torques: the arm of
``two_link_arm.py`` generalised to N joints, for scaling studies (state 2N, control N).

Each link is a uniform rod of length ``link_length`` and mass ``link_mass`` moving in the
horizontal plane (joint axes along z), so gravity does not act; M(q) qdd + C(q, qd) qd = tau
with the chain's mass matrix, plus viscous joint friction: joint i receives
tau_i - joint_damping_i * theta_i_dot. The URDF is generated for the requested N. Observation
(theta_1, theta_1_dot, ..., theta_N, theta_N_dot); action the N torques in
[-max_torque_i, max_torque_i]. ``max_torque`` and ``joint_damping`` are one number for every
joint or one per joint (inner joints drive more of the chain: a long chain needs stronger
inner motors to be controllable). One step lasts ``dt`` seconds in ``substeps`` physics steps (the
torques re-applied at each, as PyBullet clears them); a joint speed above ``max_speed`` or an
angle beyond ``max_angle`` terminates; gymnasium's TimeLimit truncates (``max_episode_steps``).
"""

from __future__ import annotations

import os
import tempfile

import gymnasium as gym
import numpy as np

from snocp.plants.envs import pybullet as pb  # imported when the first env is made
from snocp.plants.plant import Plant, check_positive

LINK_LENGTH, LINK_MASS = 0.5, 1.0


def chain_urdf(n_links: int, length: float = LINK_LENGTH, mass: float = LINK_MASS) -> str:
    izz = mass * length**2 / 12
    links = [
        '<link name="base"><inertial><origin xyz="0 0 0"/><mass value="0"/>'
        '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>'
    ]
    joints = []
    for i in range(n_links):
        links.append(
            f'<link name="link{i}"><inertial><origin xyz="{length / 2} 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="0.0005" ixy="0" ixz="0" iyy="{izz}" iyz="0" izz="{izz}"/></inertial></link>'
        )
        parent = "base" if i == 0 else f"link{i - 1}"
        offset = 0.0 if i == 0 else length
        joints.append(
            f'<joint name="j{i}" type="continuous"><parent link="{parent}"/><child link="link{i}"/>'
            f'<origin xyz="{offset} 0 0"/><axis xyz="0 0 1"/></joint>'
        )
    return '<?xml version="1.0"?><robot name="chain">' + "".join(links + joints) + "</robot>"


def _per_joint(value, n: int, name: str) -> np.ndarray:
    """A scalar repeated for n joints, or a length-n sequence, as float64."""
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size == 1:
        return np.full(n, float(arr[0]))
    if arr.size != n:
        raise ValueError(f"{name}: expected one number or {n} (one per joint), got {arr.size}")
    return arr


class ChainArmEnv(gym.Env):
    """gymnasium.Env of the PyBullet N-link chain; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        n_links: int = 3,
        dt: float = 0.05,
        substeps: int = 5,
        max_torque: float | list = 1.5,
        max_speed: float = 10.0,
        max_angle: float = 3.0,
        joint_damping: float | list = 0.0,
    ):
        check_positive(n_links=n_links, dt=dt, substeps=substeps, max_speed=max_speed, max_angle=max_angle)
        self.n, self.dt, self.substeps = int(n_links), float(dt), int(substeps)
        self.max_torque = _per_joint(max_torque, self.n, "max_torque")
        self.joint_damping = _per_joint(joint_damping, self.n, "joint_damping")
        if np.any(self.max_torque <= 0) or np.any(self.joint_damping < 0):
            raise ValueError("max_torque must be > 0 and joint_damping >= 0 for every joint")
        self.max_speed, self.max_angle = float(max_speed), float(max_angle)
        high = np.tile([max_angle, max_speed], self.n).astype(np.float32) * 1.5
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            -self.max_torque.astype(np.float32), self.max_torque.astype(np.float32), dtype=np.float32
        )
        self._client = pb.connect(pb.DIRECT)
        pb.setTimeStep(self.dt / self.substeps, physicsClientId=self._client)
        fd, path = tempfile.mkstemp(suffix=".urdf")
        with os.fdopen(fd, "w") as fh:
            fh.write(chain_urdf(self.n))
        try:
            self._robot = pb.loadURDF(
                path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self._client
            )
        finally:
            os.unlink(path)
        self._joints = list(range(self.n))
        for j in self._joints:
            pb.changeDynamics(self._robot, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=self._client)
        pb.setJointMotorControlArray(
            self._robot, self._joints, pb.VELOCITY_CONTROL, forces=[0.0] * self.n, physicsClientId=self._client
        )
        self._steps = 0

    @property
    def state(self) -> np.ndarray:
        js = pb.getJointStates(self._robot, self._joints, physicsClientId=self._client)
        return np.array([v for q, qd, _, _ in js for v in (q, qd)], dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            x = np.asarray(options["state"], dtype=np.float64).reshape(2 * self.n)
        else:
            x = self.np_random.uniform(-0.5, 0.5, 2 * self.n)
        for j in self._joints:
            pb.resetJointState(self._robot, j, float(x[2 * j]), float(x[2 * j + 1]), physicsClientId=self._client)
        self._steps = 0
        return self.state.astype(np.float32), {}

    def step(self, action):
        tau = np.clip(np.asarray(action, dtype=np.float64).reshape(self.n), -self.max_torque, self.max_torque)
        for _ in range(self.substeps):
            applied = tau
            if np.any(self.joint_damping):
                js = pb.getJointStates(self._robot, self._joints, physicsClientId=self._client)
                qd = np.array([j[1] for j in js])
                applied = tau - self.joint_damping * qd
            pb.setJointMotorControlArray(
                self._robot, self._joints, pb.TORQUE_CONTROL, forces=applied.tolist(), physicsClientId=self._client
            )
            pb.stepSimulation(physicsClientId=self._client)
        self._steps += 1
        x = self.state
        unsafe = bool(np.any(np.abs(x[1::2]) > self.max_speed) or np.any(np.abs(x[0::2]) > self.max_angle))
        obs = np.clip(x, self.observation_space.low, self.observation_space.high).astype(np.float32)
        return obs, -float(np.sum(x[0::2] ** 2)), unsafe, False, {"unsafe": unsafe}

    def close(self):
        if self._client is not None and pb.isConnected(self._client):
            pb.disconnect(self._client)
        self._client = None


def _mass_and_bias(n: int, length: float, mass: float):
    """SX symbols q, qd and the chain's M(q) and c(q, qd) = dM/dt qd - 1/2 d(qd^T M qd)/dq, with
    M(q) = sum_i m J_i^T J_i + I_zz e_i^T e_i (J_i the Jacobian of link i's centre of mass, e_i
    the row that sums its absolute angle)."""
    import casadi as ca

    q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    inertia = mass * length**2 / 12
    phi, joint, M = 0, ca.SX.zeros(2), ca.SX.zeros(n, n)
    for i in range(n):
        phi = phi + q[i]  # link i's absolute angle
        direction = ca.vertcat(ca.cos(phi), ca.sin(phi))
        J = ca.jacobian(joint + length / 2 * direction, q)
        e = ca.horzcat(ca.SX.ones(1, i + 1), ca.SX.zeros(1, n - i - 1))
        M = M + mass * J.T @ J + inertia * e.T @ e
        joint = joint + length * direction
    c = ca.jacobian(M @ qd, q) @ qd - 0.5 * ca.gradient(qd.T @ M @ qd, q)
    return q, qd, M, c


def accelerations(
    n_links: int, joint_damping: float | list = 0.0, length: float = LINK_LENGTH, mass: float = LINK_MASS
):
    """The chain's true equations as a CasADi SX Function (q, qd, tau) -> qdd: M(q) qdd = tau - D qd
    - c (:func:`_mass_and_bias`)."""
    import casadi as ca

    n = int(n_links)
    q, qd, M, c = _mass_and_bias(n, length, mass)
    tau = ca.SX.sym("tau", n)
    damping = ca.DM(_per_joint(joint_damping, n, "joint_damping"))
    return ca.Function("chain_qdd", [q, qd, tau], [ca.solve(M, tau - damping * qd - c)])


def inverse_dynamics(
    n_links: int, joint_damping: float | list = 0.0, length: float = LINK_LENGTH, mass: float = LINK_MASS
):
    """The torques of a motion, (q, qd, qdd) -> tau = M(q) qdd + c(q, qd) + D qd, as a CasADi SX
    Function: no linear solve, so an OCP over (q, qd, qdd) stays sparse and cheap to differentiate
    (``benchmarks/chain_reach.py``)."""
    import casadi as ca

    n = int(n_links)
    q, qd, M, c = _mass_and_bias(n, length, mass)
    qdd = ca.SX.sym("qdd", n)
    damping = ca.DM(_per_joint(joint_damping, n, "joint_damping"))
    return ca.Function("chain_tau", [q, qd, qdd], [M @ qdd + c + damping * qd])


def vector_field(x, u, kwargs: dict):
    """xdot = (theta_1_dot, theta_1_ddot, ...) of the chain the env kwargs describe (``n_links``,
    ``joint_damping``), for the plant registry's true dynamics (the ``oracle`` mode, ``snocp analyze``)."""
    import casadi as ca

    n = int(kwargs["n_links"])
    qdd = accelerations(n, kwargs.get("joint_damping", 0.0))(x[0::2], x[1::2], u)
    return ca.vertcat(*[v for i in range(n) for v in (x[2 * i + 1], qdd[i])])


def casadi_step(
    n_links: int,
    dt: float,
    substeps: int,
    joint_damping: float | list = 0.0,
    length: float = LINK_LENGTH,
    mass: float = LINK_MASS,
):
    """One physics substep of the true equations (x, tau) -> (x_next, dx_next/dx, dx_next/dtau),
    with x = (theta_1, theta_1_dot, ...) and PyBullet's semi-implicit Euler of length dt / substeps
    (the velocities first, then the angles with the new velocities)."""
    import casadi as ca

    n = int(n_links)
    x, tau = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", n)
    q, qd = x[0::2], x[1::2]
    h = dt / substeps
    qd_next = qd + h * accelerations(n, joint_damping, length, mass)(q, qd, tau)
    x_next = ca.vertcat(*[v for i in range(n) for v in (q[i] + h * qd_next[i], qd_next[i])])
    return ca.Function(
        "chain_substep",
        [x, tau],
        [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, tau)],
        ["x", "u"],
        ["x_next", "A", "B"],
    )


PLANT = Plant(
    id="snocp/ChainArm-v0",
    entry_point=f"{__name__}:ChainArmEnv",
    dt_kwarg="dt",
    state_setter=True,
    max_episode_steps=500,
    vector_field=vector_field,
    integrator="semi_implicit_euler",
    substeps_kwarg="substeps",
)  # labels: x0, x1, ... (theta_i, theta_i_dot interleaved)
