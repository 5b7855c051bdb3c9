# Two-link arm reaching: drive both joint angles to a goal and stop there.
# Every field is explained in docs/pipeline.md (the problem-file fields); the choices in
# docs/arm_reach.md; what it measures today in docs/results.md.
name: arm_reach

env:
  id: snocp/TwoLinkArm-v0
  dt: 0.05                  # seconds per env step = model Euler step
  kwargs:
    substeps: 5             # PyBullet physics steps per env step
    max_torque: 1.5         # N m, the action box
    max_speed: 10.0         # rad/s, safety limit (terminates)
    max_angle: 3.0          # rad, safety limit (terminates)
    max_episode_steps: 500

data:
  trajectories: 500
  max_steps: 500
  seed: 0
  start_low:  [-2.5, -2.0, -2.5, -2.0]
  start_high: [ 2.5,  2.0,  2.5,  2.0]

model:
  hidden: [64, 64]
  activation: tanh
  control_affine: true      # A(x), B(x): torques enter linearly, so B is exactly df/du

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.5
  seed: 0

ocp:
  horizon: 30
  Q: [10.0, 0.5, 10.0, 0.5]
  R: [0.1, 0.1]
  Q_terminal: [100.0, 10.0, 100.0, 10.0]
  x_lower: [-2.9, -8.0, -2.9, -8.0]
  x_upper: [ 2.9,  8.0,  2.9,  8.0]
  u_lower: [-1.5, -1.5]
  u_upper: [ 1.5,  1.5]
  ipopt:
    max_iter: 100
    tol: 1.0e-6
    warm_start_init_point: "yes"
    mu_init: 1.0e-3

structured:
  method: ltv
  sqp_iterations: 1         # one re-linearisation per MPC step (real-time iteration): the same success as 2
  line_search: true         # needed for far goals such as (2.5, -2.5) (docs/arm_reach.md)
  proximal_weight: 0.0
  step_tolerance: 1.0e-4
  qp_solver: hpipm          # the LTV QP in HPIPM (stage-structured): the same plans as IPOPT, faster

# Sampling MPC on the same learned model (snocp compare's mppi row): the best of about 100
# settings tuned as pytorch-mppi's README suggests (docs/studies/mppi.md), 1000 rollouts of 20 steps per
# control step; its success and step time are in docs/results.md.
mppi:
  num_samples: 1000
  lambda: 0.05
  noise_sigma: [0.12, 0.04]   # less noise on the light outer joint
  horizon: 20
  seed: 0

task:
  goal_state: [0.0, 0.0, 0.0, 0.0]
  goal_indices: [0, 2]      # a goal is the two joint angles
  angle_indices: [0, 2]

evaluation:
  episodes: 10
  steps: 60                 # 3 s; every episode settles within about 2.3 s
  seed: 1
  modes: [structured, autodiff]
  start_low:  [-1.0, -0.5, -1.0, -0.5]
  start_high: [ 1.0,  0.5,  1.0,  0.5]
  goal_low:  [-1.5, -1.5]
  goal_high: [ 1.5,  1.5]
  success:
    kind: final_state
    tolerance: [0.05, 0.1, 0.05, 0.1]
