# DualSMC hyperparameters, RL-Zoo format (every key but the zoo's own goes to sb3_dualsmc.DualSMC).
# `python -m sb3_dualsmc train --algo dualsmc --env <id>` reads this file by default; override a key with
# `-params key:value`. `python -m sb3_dualsmc check-configs` builds every entry. One entry per registered domain.
# Source: the paper's Table "Training hyper-parameters" (REFERENCE.md section 1); gamma, tau, buffer size and the
# proposer share come from the authors' released code, where the paper is silent.

# Column A: floor positioning. The paper trains for 10,000 episodes of at most 200 steps; n_timesteps = 1e6 is an
# upper bound of that budget (episodes shorten to ~30 steps once the task is solved).
FloorPositioning-v0:
  n_timesteps: !!float 1e6
  policy: "MlpPolicy"
  learning_rate: !!float 1e-3
  batch_size: 64
  n_particles: 100         # K
  resample_every: 8        # filter resampling every 8 steps
  proposer_fraction: 0.3   # (K - K') / K
  top_m: 3                 # M
  n_trajectories: 30       # N
  planning_horizon: 10     # H
  planner_resample_every: 3
  gamma: 0.95
  tau: 0.005
  buffer_size: 100000
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
