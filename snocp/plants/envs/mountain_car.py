"""Gymnasium's own ``MountainCarContinuous-v0``, with exact start states for data collection.

The plant is gymnasium's environment, unchanged; :class:`MountainCarAdapter` only adds a way to
start it anywhere. Its dynamics, one env step per call (the time step is implicitly 1, so a
problem file says ``env.dt: 1.0`` and the model's "derivative" is the per-step difference):

    f  = clip(action, -1, 1)
    v' = clip(v + 0.0015 f - 0.0025 cos(3 x), -0.07, 0.07)
    x' = clip(x + v', -1.2, 0.6)              (explicit in the new velocity: semi-implicit Euler)
    if x' == -1.2 and v' < 0: v' = 0          (the left wall is inelastic)

State (position x, velocity v); the hill's height is sin(3 x), so gravity pushes the car along
-cos(3 x): towards the valley bottom x = -pi/6, where cos(3 x) = 0 and the car at rest stays put.
An episode terminates at the goal, x' >= 0.45 with v' >= 0 (the default goal_velocity 0), and is
truncated by gymnasium's TimeLimit after 999 steps. The reward is +100 on the step that reaches
the goal, minus 0.1 a^2 on every step (a the action as given, before clipping). Gymnasium's
reset draws x uniformly in [-0.6, -0.4] with v = 0 and stores the state in float64; every step
stores it in float32.

Random-control rollouts from gymnasium's reset rarely leave the valley, so data collection
starts them anywhere: ``reset(options={"state": [x, v]})`` resets the inner env (seeding it as
usual) and then sets ``env.unwrapped.state`` to exactly that state.

:func:`true_step` is the same discrete map as a pure function (for tests);
``casadi_vector_field`` is its per-step difference in CasADi symbols (up to the clipping), the
true dynamics for the ``oracle`` mode and ``snocp analyze``.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from snocp.plants.plant import Plant

MIN_POSITION, MAX_POSITION = -1.2, 0.6
MAX_SPEED = 0.07
GOAL_POSITION = 0.45
POWER, GRAVITY = 0.0015, 0.0025
BOTTOM = -math.pi / 6  # cos(3 x) = 0: the valley bottom, an equilibrium at rest with action 0


def true_step(state, action: float) -> tuple[np.ndarray, bool]:
    """One step of the mountain car's discrete dynamics: ((x', v'), reached the goal).

    Written from the equations in the module docstring (in float64; gymnasium then rounds its
    stored state to float32, so compare with a tolerance of ~1e-7).
    """
    x, v = (float(s) for s in np.asarray(state, dtype=np.float64).reshape(2))
    f = min(max(float(np.asarray(action, dtype=np.float64).reshape(-1)[0]), -1.0), 1.0)
    v = min(max(v + POWER * f - GRAVITY * math.cos(3.0 * x), -MAX_SPEED), MAX_SPEED)
    x = min(max(x + v, MIN_POSITION), MAX_POSITION)
    if x <= MIN_POSITION and v < 0.0:
        v = 0.0
    return np.array([x, v]), bool(x >= GOAL_POSITION and v >= 0.0)


class MountainCarAdapter(gym.Wrapper):
    """Wraps ``gymnasium.make("MountainCarContinuous-v0")``: exact start states and a float64 state.

    ``reset(seed=..., options={"state": [x, v]})`` resets the inner env with the remaining
    options, then places the car at (x, v) and returns that observation. Without a ``state``
    option gymnasium's own reset draws the start. Start states outside the env's box
    (x in [-1.2, 0.6], |v| <= 0.07, give or take float32 rounding) are refused rather than
    silently clipped.
    """

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = dict(options or {})
        state = options.pop("state", None)
        obs, info = self.env.reset(seed=seed, options=options or None)
        if state is None:
            return obs, info
        x = np.asarray(state, dtype=np.float64).reshape(-1)
        if x.shape != (2,) or not np.all(np.isfinite(x)):
            raise ValueError(f"options['state']: expected a finite (position, velocity), got {state!r}")
        inner = self.env.unwrapped
        lo = np.array([inner.min_position, -inner.max_speed], dtype=np.float64)
        hi = np.array([inner.max_position, inner.max_speed], dtype=np.float64)
        if np.any(x < lo - 1e-6) or np.any(x > hi + 1e-6):  # 1e-6: a float32 observation is accepted
            raise ValueError(
                f"options['state']: {x.tolist()} is outside the env's box "
                f"position in [{lo[0]}, {hi[0]}], |velocity| <= {hi[1]}"
            )
        inner.state = x.copy()  # float64, as gymnasium's own reset stores it
        return x.astype(np.float32), info

    @property
    def state(self) -> np.ndarray:
        """The plant's state (position, velocity) in float64 (the observation is its float32 copy)."""
        return np.asarray(self.env.unwrapped.state, dtype=np.float64).reshape(2).copy()


def casadi_vector_field(x, u):
    """The per-step difference (x' - x, v' - v) of the map above without its clipping (dt = 1)."""
    import casadi as ca

    dv = POWER * u[0] - GRAVITY * ca.cos(3 * x[0])
    return ca.vertcat(x[1] + dv, dv)  # x' = x + v', v' = v + dv


PLANT = Plant(
    id="MountainCarContinuous-v0",
    fixed_dt=1.0,
    time_unit="step",
    state_labels=("position", "velocity"),
    control_labels=("force",),
    state_setter=True,
    wrapper=f"{__name__}:MountainCarAdapter",
    vector_field=casadi_vector_field,
    success_marks=((0, GOAL_POSITION, "flag (success)"),),  # terminated at position >= GOAL_POSITION
)
