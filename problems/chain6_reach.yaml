# 6-link planar chain reaching (state 12, control 6): drive every joint angle to a goal
# within +-0.5 rad and stop there. The two-link arm (problems/arm_reach.yaml) with every per-joint
# entry repeated 6 times, except for what a long chain needs to stay controllable (the scaling
# study of benchmarks/chain_scaling.py). The settings are explained in docs/high-dimensional.md,
# every field in docs/pipeline.md; what it measures today in docs/results.md.
name: chain6_reach

env:
  id: snocp/ChainArm-v0
  dt: 0.05                  # seconds per env step = model Euler step
  kwargs:
    n_links: 6
    substeps: 20            # PyBullet steps per env step: keep the explicit joint friction stable
    # Joint i (base first) drives the k = 6 - i outer links, whose inertia grows like k^3:
    # 1.5 * max(1, (k / 2)^2) N m, so the base can move the chain as fast as the tip.
    max_torque: [13.5, 9.375, 6.0, 3.375, 1.5, 1.5]
    # Viscous friction tau_i / 3 (terminal speed 3 rad/s), so random torques do not spin the
    # light outer links up to the speed limit.
    joint_damping: [4.5, 3.125, 2.0, 1.125, 0.5, 0.5]
    max_speed: 10.0         # rad/s, safety limit (terminates)
    max_angle: 3.0          # rad, safety limit (terminates)
    max_episode_steps: 500

data:
  trajectories: 600         # random-torque rollouts
  max_steps: 200
  seed: 0
  start_low:  [-1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0]
  start_high: [1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0]
  # Closed-loop data aggregation (snocp/runs/aggregate.py): after the random-torque data and the first
  # model, each round runs the structured MPC from starts and goals of the evaluation's boxes
  # (seeds 1000 + round, disjoint from evaluation.seed), with noise on the applied torques, adds
  # those transitions and retrains from the selected model's weights; a round's model is selected only
  # if it does at least as well on a fixed set of episodes (select: monotone, the default; seed 1000,
  # so the rounds' seeds are 1000..1000 + rounds; docs/high-dimensional.md).
  aggregation:
    rounds: 5               # the first model alone misses goals that the rounds' model reaches
    episodes: 20            # per round
    steps: 100              # per episode (as evaluation.steps)
    noise: 0.1              # Gaussian std on each applied torque, in half-ranges of its limit
    quiet_steps: 40         # the last 2 s without noise: the chain settles, the round's success means something
    epochs: 30              # retraining epochs per round
    seed: 1000
    processes: 2            # each round's episodes two at a time (not in the hash: the same episodes)

model:
  hidden: [128, 128]        # 64 wide fit the 6-link chain worse (docs/high-dimensional.md)
  activation: tanh
  control_affine: true      # A(x), B(x): torques enter linearly, so B is exactly df/du

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.5
  seed: 0
  normalize_loss: true      # angle rates ~1, accelerations ~30: unnormalised, the rates were left unfit

ocp:
  horizon: 30
  Q: [10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5]
  # Divided by (tau_i / 1.5)^2, so every joint's full torque costs the same.
  R: [0.00123457, 0.00256, 0.00625, 0.0197531, 0.1, 0.1]
  Q_terminal: [100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0]
  x_lower: [-2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0]
  x_upper: [2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0]
  u_lower: [-13.5, -9.375, -6.0, -3.375, -1.5, -1.5]
  u_upper: [13.5, 9.375, 6.0, 3.375, 1.5, 1.5]
  ipopt:
    max_iter: 100
    tol: 1.0e-6
    warm_start_init_point: "yes"
    mu_init: 1.0e-3

structured:
  method: ltv
  sqp_iterations: 1         # one re-linearisation per MPC step (real-time iteration), as the arm
  line_search: true
  proximal_weight: 0.0
  step_tolerance: 1.0e-4
  # HPIPM (snocp/control/qp.py) on the LTV QP: the same closed loop as IPOPT's (success, cost) at a
  # fraction of the step time.
  qp_solver: hpipm
  # Offset-free MPC (snocp/control/estimator.py): a constant disturbance on the joint accelerations, filtered
  # from the one-step prediction errors, added to the model along the plan (docs/high-dimensional.md).
  disturbance_gain: 0.3
  disturbance_indices: [1, 3, 5, 7, 9, 11]

task:
  goal_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  goal_indices: [0, 2, 4, 6, 8, 10]   # a goal is the 6 joint angles
  angle_indices: [0, 2, 4, 6, 8, 10]

evaluation:
  episodes: 10
  steps: 100                # 5 s
  seed: 1
  modes: [structured, autodiff_sqp]
  start_low:  [-0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5]
  start_high: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
  goal_low:  [-0.5, -0.5, -0.5, -0.5, -0.5, -0.5]
  goal_high: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
  success:
    kind: final_state
    tolerance: [0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1]   # rad, rad/s per joint at the last step
