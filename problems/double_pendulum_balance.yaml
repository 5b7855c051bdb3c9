# Double inverted pendulum on a cart: from a push off upright, balance both rods and bring the cart
# back to the middle of the track, by accelerating the cart. Unstable (the falling mode doubles in
# 0.09 s) and underactuated (two hinges, one control): random controls from upright topple it
# within about 0.4 s, so the random-control data covers only the first instants of a fall, and the
# closed-loop rounds (data.aggregation) bring the data where the controller drives. The choices are
# explained in docs/double_pendulum_balance.md, every field in docs/pipeline.md; what it measures
# today in docs/results.md.
name: double_pendulum_balance

env:
  id: snocp/DoublePendulumCart-v0
  dt: 0.02                  # seconds per env step = model Euler step (50 Hz)
  kwargs:
    substeps: 4             # RK4 steps per env step
    max_accel: 20.0         # m/s^2, cart acceleration, the action box
    x_threshold: 2.4        # m, track half-length (terminates)
    max_angle: 0.6          # rad, a rod this far from upright has fallen (terminates)
    max_episode_steps: 500

data:
  trajectories: 300         # random-acceleration rollouts; each falls after about 20 steps
  max_steps: 100
  seed: 0
  start_low:  [-0.05, -0.05, -0.05, -0.05, -0.05, -0.05]   # the env's own start: upright at rest, a little noise
  start_high: [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
  # Closed-loop rounds (snocp/runs/aggregate.py): the structured MPC from starts of the evaluation's
  # box (seeds 1001..1006), with noise on the applied control, adds its transitions and retrains.
  # Each round's model is scored on one fixed set of 20 episodes (seed 1000) and is used only if
  # it does at least as well there as the model before it (select: monotone, the default).
  aggregation:
    rounds: 6
    episodes: 20            # per round, and in the selection set
    noise: 0.1              # Gaussian std on each applied control, in half-ranges of its box
    quiet_steps: 75         # the last 1.5 s without noise: the episode settles, its success means something
    epochs: 30              # retraining epochs per round, from the selected model's weights
    seed: 1000
    processes: 2            # each round's episodes two at a time (not in the hash: the same episodes)

model:
  hidden: [64, 64]
  activation: tanh
  control_affine: true      # A(x), B(x): the acceleration enters linearly, so B is exactly df/du
  normalize: true           # A, B around the least-squares linear model, on standardized inputs

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.2
  seed: 0
  normalize_loss: true      # each xdot entry's error over its spread: angle accelerations dwarf the rest

ocp:
  horizon: 50               # 1 s
  Q: [10.0, 20.0, 20.0, 1.0, 0.1, 0.1]
  R: [0.001]
  Q_terminal: [100.0, 200.0, 200.0, 10.0, 1.0, 1.0]
  x_lower: [-2.2, -0.6, -0.6, -8.0, -15.0, -15.0]   # the track and the fall as (soft) state bounds
  x_upper: [2.2, 0.6, 0.6, 8.0, 15.0, 15.0]
  u_lower: [-20.0]
  u_upper: [20.0]
  soft_bound_weight: 1000.0

structured:
  method: ltv
  sqp_iterations: 2         # re-linearisations per MPC step at most
  line_search: true
  qp_solver: hpipm

task:
  goal_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  goal_indices: []          # the goal is fixed: upright, the cart at rest in the middle

evaluation:
  episodes: 10
  steps: 250                # 5 s
  seed: 1
  modes: [structured, autodiff_sqp]
  start_low:  [-0.5, -0.15, -0.15, -0.2, -0.3, -0.3]    # a push: up to 0.15 rad off upright, moving
  start_high: [0.5, 0.15, 0.15, 0.2, 0.3, 0.3]
  success:
    kind: hold
    tolerance: [0.05, 0.05, 0.05, null, null, null]     # m, rad, rad; null = unchecked
    hold_time: 1.0
