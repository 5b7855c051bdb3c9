# gymnasium's own Pendulum-v1, which snocp does not ship: swing up and hold, from a problem file
# alone (no code). Run:  snocp solve examples/gym_pendulum/swingup.yaml
# The observation (cos theta, sin theta, theta_dot) is the model's state; the env declares its
# step (env.unwrapped.dt = 0.05 s), so env.dt is left out. Pendulum-v1 has no state setter: data
# and episodes start from its own seeded reset (theta uniform in [-pi, pi]), so no start boxes.
name: gym_pendulum_swingup

env:
  id: Pendulum-v1
  state_labels: ["cos theta", "sin theta", "theta_dot [rad/s]"]
  control_labels: ["torque [N m]"]

data:
  trajectories: 500
  max_steps: 200            # Pendulum's own TimeLimit
  seed: 0
  hold_steps: 2             # each random torque held 0.1 s: swings reach the upright region

model:
  hidden: [64, 64]
  control_affine: true
  state_offset: [1.0, 0.0, 0.0]     # x_o at upright

train:
  epochs: 100
  seed: 0
  normalize_loss: true

ocp:
  horizon: 30               # 1.5 s
  Q: [10.0, 10.0, 0.1]
  R: [0.01]
  Q_terminal: [100.0, 100.0, 1.0]
  x_lower: [-1.5, -1.5, -10.0]      # off the edge of what the plant reaches (|cos|, |sin| <= 1, |theta_dot| <= 8)
  x_upper: [ 1.5,  1.5,  10.0]
  u_lower: [-2.0]
  u_upper: [ 2.0]
  soft_bound_weight: 1000.0
  ipopt: {max_iter: 100, tol: 1.0e-6}

structured:
  sqp_iterations: 8
  first_iterations: 30
  qp_solver: hpipm          # the LTV QPs in HPIPM (stage-structured): the same plans as IPOPT QPs, faster

task:
  goal_state: [1.0, 0.0, 0.0]       # upright at rest: cos = 1, sin = 0

evaluation:
  episodes: 10
  steps: 200                # 10 s, Pendulum's episode
  seed: 1
  modes: [structured, autodiff]
  success:
    kind: hold
    tolerance: [0.05, 0.3, 0.5]     # |1 - cos| <= 0.05 (about 18 degrees), held 1 s
    hold_time: 1.0
