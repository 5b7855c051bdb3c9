# Cart-pole swing-up: swing the pole from hanging down (theta = 0) to upright (theta = pi)
# by accelerating the cart, and balance it there.
# Every field is explained in docs/pipeline.md (the problem-file fields); the choices in
# docs/cartpole_swingup.md; what it measures today in docs/results.md.
name: cartpole_swingup

env:
  id: snocp/CartPoleSwingUp-v0
  dt: 0.05                  # seconds per env step = model Euler step
  kwargs:
    substeps: 4             # RK4 steps per env step (h = 0.0125 s)
    max_accel: 10.0         # m/s^2, cart acceleration, the action box
    x_threshold: 2.4        # m, track half-length (terminates)
    max_cart_speed: 10.0    # m/s, safety limit on |x_dot| (terminates)
    max_speed: 15.0         # rad/s, safety limit on |theta_dot| (terminates)
    max_angle: 6.2832       # rad, safety limit on |theta| (terminates): one full turn
    max_episode_steps: 500

# Random-control rollouts started from hanging down would never reach the upright region the
# controller has to work in, so the data trajectories start spread over the state space: the
# cart anywhere on most of the track and the pole at any angle, theta in [-pi - 0.5, pi + 0.5].
data:
  trajectories: 500
  max_steps: 500
  seed: 0
  start_low:  [-2.0, -2.0, -3.64, -8.0]
  start_high: [ 2.0,  2.0,  3.64,  8.0]

model:
  hidden: [64, 64]
  activation: tanh
  # xdot = A (x - x_o) + B u with x_o = upright: A is a secant through x_o, so it equals the
  # Jacobian where balancing needs it (with x_o = 0, A at upright has the wrong sign).
  state_offset: [0.0, 0.0, 3.14159265, 0.0]
  control_affine: true      # A(x), B(x): B is exactly df/du (the cart-pole is control-affine)

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.5
  seed: 0

ocp:
  horizon: 50               # 2.5 s; a swing-up from rest takes about 1.5 s at 10 m/s^2
  Q: [1.0, 0.1, 10.0, 0.1]
  R: [0.01]
  Q_terminal: [10.0, 1.0, 100.0, 10.0]
  x_lower: [-2.2, -8.0, -6.0, -12.0]   # the track limit as a state bound
  x_upper: [ 2.2,  8.0,  6.0,  12.0]
  u_lower: [-10.0]
  u_upper: [ 10.0]
  soft_bound_weight: 1000.0   # soft state bounds: a cart already past 2.2 m still gives a feasible QP
  ipopt:
    max_iter: 100
    tol: 1.0e-6
    warm_start_init_point: "yes"
    mu_init: 1.0e-3

structured:
  method: ltv
  sqp_iterations: 8         # re-linearisations per MPC step at most (stops when the plan settles)
  first_iterations: 30      # the first step starts from a hanging, zero-control guess
  line_search: true
  proximal_weight: 0.0
  step_tolerance: 1.0e-4
  qp_solver: hpipm          # the LTV QP in HPIPM: the same closed loop as IPOPT QPs, faster
  ipopt:                    # (with qp_solver: ipopt) the LTV QPs solve more reliably from IPOPT's own starting point
    max_iter: 300
    tol: 1.0e-6

task:
  goal_state: [0.0, 0.0, 3.14159265, 0.0]
  goal_indices: []          # the goal is fixed: upright, cart at rest (so no goal_low/goal_high)
  angle_indices: [2]

evaluation:
  episodes: 10
  steps: 120                # 6 s
  seed: 1
  modes: [structured, autodiff]
  start_low:  [-0.05, -0.05, -0.05, -0.05]   # hanging down at rest, with a little noise
  start_high: [ 0.05,  0.05,  0.05,  0.05]
  success:
    kind: hold
    tolerance: [null, null, 0.1, 0.5]        # null = unchecked
    hold_time: 1.0
