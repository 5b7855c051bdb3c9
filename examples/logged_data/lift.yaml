# A model learned only from a log of a machine snocp has no simulator of (see machine.py).
#   python record_log.py && snocp train lift.yaml && python drive.py
name: motor_lift

env:                          # no env.id: there is no plant; the time step comes from the log's t
  state_labels: ["theta [rad]", "theta_dot [rad/s]"]
  control_labels: ["motor command"]

data:
  source: log.csv             # npz or CSV of (trajectory, t, x, u) rows; see docs/own-system.md
  state_columns: [theta, theta_dot]
  control_columns: [u]

model:
  hidden: [32, 32]
  control_affine: true
  state_offset: [1.0, 0.0]    # x_o at the goal

train:
  epochs: 150
  normalize_loss: true        # theta_dot and theta_ddot differ in scale by ~50x
  seed: 0

ocp:
  horizon: 25                 # 0.5 s
  Q: [10.0, 0.1]
  R: [0.1]
  Q_terminal: [100.0, 1.0]
  x_lower: [-3.0, -10.0]
  x_upper: [ 3.0,  10.0]
  u_lower: [-1.0]
  u_upper: [ 1.0]
  soft_bound_weight: 1000.0
  ipopt: {max_iter: 100, tol: 1.0e-6}

task:
  goal_state: [1.0, 0.0]      # lift the arm to 1 rad and hold it there
  goal_indices: [0]           # the goal angle can be changed per episode: controller.reset(goal=[...])
