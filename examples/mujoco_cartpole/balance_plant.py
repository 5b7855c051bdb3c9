"""gymnasium's MuJoCo InvertedPendulum-v5 for snocp: a state setter, so that data and episodes can
start where the task is (the pole near upright), and its labels.

The state is MuJoCo's (qpos, qvel) = (cart position [m], pole angle [rad], cart velocity [m/s],
pole angular velocity [rad/s]), which is the env's observation. ``set_state`` puts the simulator
in it exactly. The env declares its step (``env.unwrapped.dt`` = 0.04 s) and terminates when the
pole leaves |angle| <= 0.2 rad: an unstable plant. Importing this file registers the Plant.
"""

import numpy as np

import snocp


def set_state(env, x):
    """MuJoCo's own setter: the cart and the pole at x = (qpos, qvel)."""
    env.unwrapped.set_state(np.asarray(x[:2], dtype=np.float64), np.asarray(x[2:], dtype=np.float64))


snocp.register_plant(
    snocp.Plant(
        id="InvertedPendulum-v5",
        state_setter=set_state,
        state_labels=("cart x [m]", "pole angle [rad]", "cart v [m/s]", "pole rate [rad/s]"),
        control_labels=("force",),
    )
)
