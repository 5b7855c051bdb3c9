# A user's plant in its own file (torque_pendulum.py, beside this file): swing up and hold.
# Run from anywhere:  snocp solve examples/own_plant/swingup.yaml
name: torque_pendulum_swingup

env:
  import: torque_pendulum.py        # a .py path relative to this file, or a module name
  id: examples/TorquePendulum-v0    # registered by that file; dt comes from the env (its self.dt)
  kwargs:
    max_torque: 5.0                 # N m, below m g l = 9.81: it must swing up

data:
  trajectories: 300
  max_steps: 100
  seed: 0
  start_low:  [-3.5, -6.0]          # random starts anywhere, so the data cover the upright region
  start_high: [ 3.5,  6.0]

model:
  hidden: [64, 64]
  control_affine: true
  state_offset: [3.14159265, 0.0]   # x_o at the goal: A is exact there (docs/own-system.md)

train:
  epochs: 100
  seed: 0

ocp:
  horizon: 40                       # 2 s
  Q: [10.0, 0.1]
  R: [0.01]
  Q_terminal: [100.0, 1.0]
  x_lower: [-7.0, -12.0]            # loose: keep bounds off the edge of what the plant reaches
  x_upper: [ 7.0,  12.0]
  u_lower: [-5.0]
  u_upper: [ 5.0]
  soft_bound_weight: 1000.0
  wrap_angles: true                 # theta - pi wrapped (2 sin(e/2)): upright costs the same from either side;
                                    # it also turns on model.wrap_offset (the model's x - x_o wrapped the same way)
  ipopt: {max_iter: 100, tol: 1.0e-6}

structured:
  sqp_iterations: 8
  first_iterations: 30
  qp_solver: hpipm          # the LTV QPs in HPIPM (stage-structured): the same plans as IPOPT QPs, faster

task:
  goal_state: [3.14159265, 0.0]
  angle_indices: [0]

evaluation:
  episodes: 10
  steps: 120                        # 6 s
  seed: 1
  modes: [structured, autodiff]
  start_low:  [-0.1, -0.1]
  start_high: [ 0.1,  0.1]
  success:
    kind: hold
    tolerance: [0.15, 0.5]
    hold_time: 1.0
