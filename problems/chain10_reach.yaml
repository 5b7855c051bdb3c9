# 10-link planar chain reaching (state 20, control 10): drive every joint angle to a goal
# within +-0.5 rad and stop there. The two-link arm (problems/arm_reach.yaml) with every per-joint
# entry repeated 10 times, except for what a long chain needs to stay controllable (the scaling
# study of docs/performance.md, benchmarks/chain_scaling.py; results in docs/chain.md).
# Every field is explained in docs/pipeline.md (the problem-file fields).
name: chain10_reach

env:
  id: snocp/ChainArm-v0
  dt: 0.05                  # seconds per env step = model Euler step
  kwargs:
    n_links: 10
    substeps: 40            # PyBullet steps per env step: at 20, 0.11 % of random-torque steps gave bogus
                            # accelerations (up to 2000 rad/s^2) that dominated the loss (docs/chain.md)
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
  # No data.aggregation at N = 10 since 0.14: the file's budget goes into three independently
  # fitted members (train.members) instead. With them the rounds' models did worse than the first
  # (0.70 / 0.70 / 0.80 / 0.60 against 0.85 for its own episodes; select: best kept it) and the
  # rounds cost 27 min. The single net's rounds (4 rounds, select: best, docs/chain.md 0.7-0.12)
  # gave 52/80 held out against the members' 60/80 (docs/chain.md, 0.13 and 0.14).

model:
  hidden: [128, 128]        # 64 wide fit the 6-link chain worse (docs/performance.md)
  activation: tanh
  control_affine: true      # A(x), B(x): torques enter linearly, so B is exactly df/du
  # A, B learned around the least-squares linear model on standardized inputs (folded into a plain
  # net for the export): validation loss 0.278 -> 0.096 for the first model, 0/10 -> 2/10 (docs/chain.md, 0.6)
  normalize: true

train:
  epochs: 150
  batch_size: 128
  lr: 1.0e-3
  val_fraction: 0.2         # 0.5 held out half the data while the net overfit (train 0.057, validation 0.096)
  seed: 0
  normalize_loss: true      # angle rates ~1, accelerations ~30: unnormalised, the rates were left unfit
  # The multi-step loss (10 Euler steps of the model under the recorded torques): the MPC's 30-step
  # predictions drift at N = 10 (0.37 rad median); with it 6/10 instead of 2/10, each epoch ~2x the cost
  rollout_steps: 10
  # float32 fits in 0.58 of float64's time (first model 9.6 min against 17.2) to the same
  # validation loss (0.101) and the same closed loop (31/50 against 32/50; docs/chain.md, 0.8)
  precision: float32
  # The mean of 3 fits with the seeds 0, 1, 2 (their own initial weights, batches and split), one
  # structured net 384 wide: 60/80 held out against the members' 50, 18, 45 alone (docs/chain.md, 0.13).
  members: 3
  # All three side by side on the 2 cores (8.2 s an epoch each, 20.7 min in all; 2 at a time: two
  # waves, about 26 min; docs/chain.md, 0.14). Not in the hash: the same fits.
  processes: 3

ocp:
  horizon: 30
  Q: [10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5, 10.0, 0.5]
  # 0.03 / (tau_i / 1.5)^2, so every joint's full torque costs the same (0.1 / (...) until 0.6;
  # 0.3 of it as in chain8_reach.yaml, docs/chain.md, 0.7).
  R: [4.8e-05, 7.31595e-05, 0.000117187, 0.000199917, 0.000370371, 0.000768, 0.001875, 0.00592593, 0.03, 0.03]
  Q_terminal: [100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0, 100.0, 10.0]
  x_lower: [-2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0, -2.9, -8.0]
  x_upper: [2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0, 2.9, 8.0]
  u_lower: [-37.5, -30.375, -24.0, -18.375, -13.5, -9.375, -6.0, -3.375, -1.5, -1.5]
  u_upper: [37.5, 30.375, 24.0, 18.375, 13.5, 9.375, 6.0, 3.375, 1.5, 1.5]
  # ocp.plan (plan each episode, then track the plan) is not set: on the exact equations it lifts
  # this controller from 39/50 to 48/50, on this model it gives 53/80 held out against 52/80, and
  # driving the rounds with it made the model worse (44/80; docs/chain.md, 0.11).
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
  # HPIPM (snocp/qp.py) on the LTV QP: the same closed loop as IPOPT's (success, cost) at a
  # fifth of the step time (docs/chain.md).
  qp_solver: hpipm
  # Offset-free MPC (snocp/mpc.py), as the 8-link file: 0.6's model went from 14/40 to 25/40 held
  # out with it at evaluation alone, and the rounds driven with it succeed 0.55-0.85 (docs/chain.md, 0.7).
  # Gain 0.6 (0.3 until 0.8): the estimate follows the learned model's spurious spring at rest faster;
  # 59/80 against 54/80 held out on 0.8's model; trained into the rounds 6/10 and 52/80 held out with the
  # bitwise-reproducible training of 0.10 (docs/chain.md, 0.9 and 0.10).
  disturbance_gain: 0.6
  # On every state entry since 0.18 (on the 10 rates until then): the learned angle rows put
  # 0.03-0.11 rad/s of drift on a chain at rest, which no rate-row estimate cancels, and the
  # chain stood 0.02-0.05 rad off its goal (final error median over 80 held-out episodes
  # 0.0519 -> 0.0259, the same 60/80; docs/chain.md, 0.18).
  disturbance_indices: null
  # The stage cost on u - u_s, u_s the torque that holds the goal under the model plus d
  # (offset-free MPC's target calculation): with the above, 61/80 held out, final error median 0.0154.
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
