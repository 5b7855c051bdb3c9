# The seed sweep's floors: `python benchmarks/sweep.py --check [NAME ...]` runs each problem's
# modes on `episodes` held-out episodes of `seed` (a mode's own `episodes` where it is slow) and
# exits with status 1 when a figure falls below its floor. `ci: true`: checked by .ci/run on every
# change (`--check --ci`); the chains train for 10-26 minutes and are checked by hand before a release.
#
# Floors: success_rate and mean_env_return are minimums, final_error_median a maximum. Each
# floor is the measured figure (docs/seed-sweeps.md) less at most one episode's worth, except where
# the task demands every episode (the mountain car). IPOPT's modes (`autodiff`) step 10-40x slower
# than the structured SQP, so CI runs fewer of their episodes (the default CI run stays within 15 min).

mountain_car:
  problem: problems/mountain_car.yaml
  seed: 1000
  episodes: 100
  ci: true
  floors:
    structured: {success_rate: 1.0, mean_env_return: 93.0}
    autodiff: {episodes: 4, success_rate: 1.0, mean_env_return: 92.0}

arm_reach:
  problem: problems/arm_reach.yaml
  seed: 1000
  episodes: 100
  ci: true
  floors:
    structured: {success_rate: 0.99, final_error_median: 0.02}
    autodiff: {episodes: 4, success_rate: 0.75, final_error_median: 0.02}

cartpole_swingup:
  problem: problems/cartpole_swingup.yaml
  seed: 1000
  episodes: 100
  ci: true
  floors:
    structured: {success_rate: 0.99, final_error_median: 0.01}
    autodiff: {episodes: 4, success_rate: 0.75, final_error_median: 0.01}

# Unstable and underactuated; its model is the one the aggregation rounds selected (a few
# minutes from an empty cache). Seed 5000 is far from the rounds' seeds (1000..1006).
double_pendulum_balance:
  problem: problems/double_pendulum_balance.yaml
  seed: 5000
  episodes: 100
  ci: true
  floors:
    structured: {success_rate: 0.96, final_error_median: 0.01}

# The chains: the structured mode only (the tangent SQP's step is 10-30x slower at N = 8-10).
# Seed 5000 is far from the aggregation rounds' seeds (data.aggregation.seed + r: training data).
chain6_reach:
  problem: problems/chain6_reach.yaml
  seed: 5000
  episodes: 100
  ci: false
  floors:
    structured: {success_rate: 0.99, final_error_median: 0.03}

chain8_reach:
  problem: problems/chain8_reach.yaml
  seed: 5000
  episodes: 100
  ci: false
  floors:
    structured: {success_rate: 0.94, final_error_median: 0.03}

chain10_reach:
  problem: problems/chain10_reach.yaml
  seed: 5000
  episodes: 100
  ci: false
  floors:
    structured: {success_rate: 0.88, final_error_median: 0.02}
