# 10-link planar chain reaching (state 20, control 10): drive every joint angle to a goal
# within +-0.5 rad and stop there. The two-link arm (problems/arm_reach.yaml) with every per-joint
# entry repeated 10 times, except for what a long chain needs to stay controllable (the scaling
# study of benchmarks/chain_scaling.py). The settings are explained in docs/high-dimensional.md,
# every field in docs/pipeline.md; what it measures today in docs/results.md; how the file got its
# settings in docs/studies/chain-n10.md.
name: chain10_reach

env:
  id: snocp/ChainArm-v0
  dt: 0.05                  # seconds per env step = model Euler step
  kwargs:
    n_links: 10
    substeps: 40            # PyBullet steps per env step: at 20, a few random-torque steps gave bogus
                            # accelerations (up to 2000 rad/s^2) that dominated the loss
    # Joint i (base first) drives the k = 10 - i outer links, whose inertia grows like k^3:
    # 1.5 * max(1, (k / 2)^2) N m, so the base can move the chain as fast as the tip.
    max_torque: [37.5, 30.375, 24.0, 18.375, 13.5, 9.375, 6.0, 3.375, 1.5, 1.5]
    # Viscous friction tau_i / 3 (terminal speed 3 rad/s), so random torques do not spin the
    # light outer links up to the speed limit.
    joint_damping: [12.5, 10.125, 8.0, 6.125, 4.5, 3.125, 2.0, 1.125, 0.5, 0.5]
    max_speed: 10.0         # rad/s, safety limit (terminates)
    max_angle: 3.0          # rad, safety limit (terminates)
    max_episode_steps: 500

data:
  trajectories: 600         # random-torque rollouts
  max_steps: 200
  seed: 0
  start_low:  [-1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0, -1.5, -1.0]
  start_high: [1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0, 1.5, 1.0]
  # No data.aggregation at N = 10: the file's budget goes into three independently fitted members
  # (train.members) instead. With them the rounds' models did worse than the first, and a single
  # net's rounds did worse held out than the members' mean (docs/studies/chain-n10.md).

model:
  hidden: [128, 128]        # 64 wide fit the 6-link chain worse (docs/high-dimensional.md)
  activation: tanh
  control_affine: true      # A(x), B(x): torques enter linearly, so B is exactly df/du
  # A, B learned around the least-squares linear model on standardized inputs (folded into a plain
  # net for the export): the first model's validation loss cut to about a third
  normalize: true

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.2         # 0.5 held out half the data while the net overfit (train 0.057, validation 0.096)
  seed: 0
  normalize_loss: true      # angle rates ~1, accelerations ~30: unnormalised, the rates were left unfit
  # The multi-step loss (10 Euler steps of the model under the recorded torques): the MPC's 30-step
  # predictions drift at N = 10 without it; each epoch costs about twice as much
  rollout_steps: 10
  # float32 fits in about 0.6 of float64's time to the same validation loss and the same
  # closed loop
  precision: float32
  # The mean of 3 fits with the seeds 0, 1, 2 (their own initial weights, batches and split), one
  # structured net 384 wide: better held out than any member alone (docs/studies/chain-n10.md).
  members: 3
  # All three side by side (on 2 cores sooner than 2 at a time in two waves). Not in the hash:
  # the same fits.
  processes: 3

ocp:
  horizon: 30
  # Rate weights 5 (were 0.5): the chain's rates damped, so the inner joints do not throw the outer
  # links that the weak ninth and tenth motors must then catch (docs/studies/chain-n10.md)
  Q: [10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0, 10.0, 5.0]
  # 0.03 / (tau_i / 1.5)^2, so every joint's full torque costs the same (as in chain8_reach.yaml).
  R: [4.8e-05, 7.31595e-05, 0.000117187, 0.000199917, 0.000370371, 0.000768, 0.001875, 0.00592593, 0.03, 0.03]
  Q_terminal: [100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0]
  x_lower: [-2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0]
  x_upper: [2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0]
  u_lower: [-37.5, -30.375, -24.0, -18.375, -13.5, -9.375, -6.0, -3.375, -1.5, -1.5]
  u_upper: [37.5, 30.375, 24.0, 18.375, 13.5, 9.375, 6.0, 3.375, 1.5, 1.5]
  # ocp.plan (plan each episode, then track the plan) is not set: it lifts this controller on the
  # chain's exact equations, not on the learned model (docs/high-dimensional.md).
  # Each episode's reference moves from the start to the goal along a minimum-jerk path in 3 s
  # (snocp/control/approach.py) instead of asking for the whole distance at the first step.
  approach_time: 3.0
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
  # Offset-free MPC (snocp/control/estimator.py), as the 8-link file. Gain 0.6 rather than 0.3: the estimate
  # follows the learned model's spurious spring at rest faster (docs/high-dimensional.md).
  disturbance_gain: 0.6
  # On every state entry, not only the rates: the learned angle rows put 0.03-0.11 rad/s of drift
  # on a chain at rest, which no rate-row estimate cancels, and the chain stood a little off its goal.
  disturbance_indices: null
  # The stage cost on u - u_s, u_s the torque that holds the goal under the model plus d
  # (offset-free MPC's target calculation): with the above, the stand-off at the goal is gone.
  target_control: true

task:
  goal_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  goal_indices: [0, 2, 4, 6, 8, 10, 12, 14, 16, 18]   # a goal is the 10 joint angles
  angle_indices: [0, 2, 4, 6, 8, 10, 12, 14, 16, 18]

evaluation:
  episodes: 10
  steps: 100                # 5 s
  seed: 1
  modes: [structured, autodiff_sqp]
  start_low:  [-0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5]
  start_high: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
  goal_low:  [-0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5, -0.5]
  goal_high: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
  success:
    kind: final_state
    tolerance: [0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1, 0.05, 0.1]   # rad, rad/s per joint at the last step
