# gymnasium's MuJoCo InvertedPendulum-v5 (pip install -c constraints.txt -e '.[mujoco]'): move the
# cart to x = 0.3 m and hold it there with the pole balanced. The env terminates as soon as the pole
# leaves |angle| <= 0.2 rad, so random controls from its own reset fall within a few steps; with
# the state setter of balance_plant.py the data starts across the region the task lives in, and the
# random controls are held briefly and scaled down so the rollouts last.
# Run:  snocp solve examples/mujoco_cartpole/balance.yaml
name: mujoco_cartpole_balance

env:
  id: InvertedPendulum-v5
  import: [balance_plant.py]

data:
  trajectories: 400
  max_steps: 60
  seed: 0
  start_low:  [-0.5, -0.15, -0.5, -0.5]
  start_high: [ 0.5,  0.15,  0.5,  0.5]
  control_scales: [1.0, 0.3]

model:
  hidden: [64, 64]
  control_affine: true

train:
  epochs: 60
  seed: 0
  normalize_loss: true

ocp:
  horizon: 25               # 1 s
  Q: [10.0, 20.0, 0.1, 0.1]
  R: [0.01]
  Q_terminal: [100.0, 200.0, 1.0, 1.0]
  x_lower: [-0.9, -0.18, -5.0, -10.0]   # inside the env's termination box
  x_upper: [ 0.9,  0.18,  5.0,  10.0]
  u_lower: [-3.0]
  u_upper: [ 3.0]
  soft_bound_weight: 1000.0

structured:
  qp_solver: hpipm

task:
  goal_state: [0.3, 0.0, 0.0, 0.0]

evaluation:
  episodes: 10
  steps: 150                # 6 s
  seed: 1
  start_low:  [-0.2, -0.05, -0.1, -0.1]
  start_high: [ 0.2,  0.05,  0.1,  0.1]
  modes: [structured, autodiff]
  success:
    kind: hold
    tolerance: [0.05, 0.05, 0.2, 0.5]
    hold_time: 1.0
