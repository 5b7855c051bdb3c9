# Mountain car (gymnasium's own MountainCarContinuous-v0): swing back, then climb to the flag.
# Every field is explained in docs/pipeline.md (the problem-file fields); the choices are discussed
# in docs/mountain_car.md; what it measures today in docs/results.md.
name: mountain_car

env:
  id: MountainCarContinuous-v0
  dt: 1.0                   # the env's step is implicitly 1: the model's xdot is the per-step difference

data:
  trajectories: 500
  # The starts are spread over the whole state box below, so the rollouts need not travel to
  # cover it. 100 steps is more than one swing through the valley (period ~72 steps); random
  # control barely changes the car's energy, so a longer rollout only retraces the same orbit.
  # 500 x 100 gives ~40k samples (114 rollouts end early at the goal) and every cell of a 9 x 7
  # grid over the box holds samples.
  max_steps: 100
  seed: 0
  start_low:  [-1.2, -0.07]
  start_high: [ 0.6,  0.07]

model:
  hidden: [64, 64]
  activation: tanh
  # xdot = A (x - x_o) + B u: x_o at the valley bottom (-pi/6, 0), the true equilibrium at rest
  # with zero force. With x_o = 0 the model must have an equilibrium at x = 0, where gravity
  # (-0.0025 cos 3x) is strongest, and A must hold -0.0025 cos(3x) / x, singular there: with
  # x_o = 0 (same data, training and OCP) neither mode reached the goal. With
  # x_o at the bottom A's gravity entry is the smooth secant -0.0025 sin(3y) / y, y = x + pi/6.
  state_offset: [-0.5235987755982988, 0.0]
  control_affine: true      # A(x), B(x): B is exactly df/du (the force enters linearly)

train:
  epochs: 300               # tiny targets (|dv| < 0.004): val loss 4.6e-6 after 60 epochs, 2.3e-6 after 300
  batch_size: 256
  lr: 1.0e-3
  val_fraction: 0.5
  seed: 0

ocp:
  # 50 steps: most of a swing-back-and-climb (~75-85 env steps from gymnasium's starts), so with the
  # strong terminal cost the plan sees that going left first pays. At 30-40 the modes push right and
  # stall; at 70-80 every mode fails, the exact-derivative modes included (docs/mountain_car.md).
  horizon: 50
  # Position to the goal at every step: reach it soon. No velocity weight: gymnasium only asks for
  # v >= 0 at the flag, and a pull towards v = 0 would work against the swing.
  Q: [1.0, 0.0]
  # Gymnasium charges 0.1 a^2 per step, but what costs return is time: every step at |a| = 1 costs
  # 0.1. R = 0.1 with Q_terminal = 1000 reached the goal in the fewest steps in structured mode;
  # R = 1, R = 5 or Q_terminal = 100 sometimes made it push right first and take a second swing
  # (~130-160 steps) or fail.
  R: [0.1]
  Q_terminal: [1000.0, 0.0] # end the plan at the goal
  x_lower: [-1.2, -0.07]
  x_upper: [ 0.6,  0.07]
  u_lower: [-1.0]
  u_upper: [ 1.0]
  ipopt:
    max_iter: 100
    tol: 1.0e-6
    warm_start_init_point: "yes"
    mu_init: 1.0e-3

structured:
  method: ltv
  sqp_iterations: 2
  proximal_weight: 0.0
  step_tolerance: 1.0e-4
  qp_solver: hpipm          # the LTV QP in HPIPM (stage-structured)
  # No exact-tangent fallback: the fallback's steps plan on the exact tangent, whose plans reach
  # the flag more slowly; near the flag the learned model overstates the force (dv/du 1.9e-3
  # against the true 1.5e-3 at x = 0.45) and understates gravity, so a slow approach can stall
  # just short of 0.45, where the model says the car still climbs. Held-out seed sweeps with and
  # without the fallback: docs/results.md; why: docs/mountain_car.md.
  exact_fallback: false

task:
  goal_state: [0.5, 0.0]    # just beyond the flag at 0.45, so the plan does not stop short of it
  goal_indices: []          # a fixed goal

evaluation:
  episodes: 20
  steps: 999                # gymnasium's own step limit
  seed: 1
  modes: [structured, autodiff]
  # no start_low/high: gymnasium's reset draws the start (x in [-0.6, -0.4], v = 0) from the seed
  success:
    kind: terminated        # gymnasium terminates exactly when the car reaches the goal
