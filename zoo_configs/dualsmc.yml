# DualSMC hyperparameters, RL-Zoo format (every key but the zoo's own goes to sb3_dualsmc.DualSMC).
# `python -m sb3_dualsmc train --algo dualsmc --env <id>` reads this file by default; override a key with
# `-params key:value`. `python -m sb3_dualsmc check-configs` builds every entry. One entry per registered domain.
# Source: the paper's Table "Training hyper-parameters" (REFERENCE.md section 1); gamma, tau, buffer size and the
# proposer share come from the authors' released code, where the paper is silent.

# Column A: floor positioning. The paper trains for 10,000 episodes of at most 200 steps; this entry's recipe (the
# schedule at its end) was measured from scratch to 250,000 steps (2,515 episodes): 100.0 % / 25.1 steps on 1,000
# held-out episodes, the shipped agent (docs/results.md, "The recipe from scratch on the fixed code").
FloorPositioning-v0:
  n_timesteps: !!float 2.5e5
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
  learning_starts: 5000    # 5,000 steps (25 episodes) of random actions, plus the noise below
  train_freq: 1
  gradient_steps: 1
  # Exploration (the paper is silent): temporally correlated Ornstein-Uhlenbeck noise on the executed action while
  # learning (never in predict). Without it the agent almost never meets the true target and learns nothing: 0 % at
  # 40,000 steps (docs/results.md); with it the fully observed agent reaches 100 % / 21.4 steps by 15,000 steps.
  noise_type: "ornstein-uhlenbeck"
  noise_std: 0.5
  # What made both floors learnable together (the paper is silent on all four; docs/results.md, "One floor at a time"):
  # - Fourier features of the state (5 octaves) for T, Q and pi, so that the networks can tell apart the two floors'
  #   states on either side of the middle wall (0.02 apart, opposite ways to the target); Z keeps the plain state.
  policy_kwargs: "dict(state_fourier_frequencies=5, fourier_networks=('transition_model', 'critic', 'actor'))"
  # - a fifth of the training episodes acted at random, so the floor the policy currently fails keeps being visited;
  exploration_episodes: 0.2
  # - 3-step critic targets (the +100 at the target's rim reaches back faster);
  n_steps: 3
  # - a wider policy (target entropy 0 instead of -|A| = -2), so the planner's 30 proposals differ enough for Q to choose.
  target_entropy: 0.0
  # Once both floors are learned the wide policy makes the planner wander, and the paper's -2 pays (docs/results.md,
  # "A narrower policy once learned"). The recipe's later changes, on a schedule of env steps: the DPF-style density
  # proposer from 90k (the adversarial one mode-collapses onto one floor where the floors look alike), uniform
  # reference negatives for Z from 180k, the paper's target entropy -|A| = -2 from 210k. Measured from scratch in one
  # command (benchmarks/floor_positioning.py --schedule, seed 1): 100.0 % / 25.1 steps stochastic, 99.7 % / 24.8
  # deterministic on 1,000 held-out episodes at 250k.
  callback:
    - sb3_dualsmc.common.callbacks.HyperparameterSchedule:
        schedule: {90000: {proposer_loss: density}, 180000: {discriminator_uniform_negatives: 16},
                   210000: {target_entropy: auto}}
  # An unbiased subsample of 16 + 16 of the K + K negatives in Z's loss (speed: docs/results.md, "Speed").
  discriminator_negatives: 16

# Column C: modified Reacher (paper's Table "Training hyper-parameters", REFERENCE.md section 1). The paper trains for
# 5,000 episodes of 50 steps (Reacher-v5's time limit, which never terminates early): n_timesteps = 250,000 exactly.
# The state is 8-D (cos/sin of the joints, their velocities, the target position) and the reward dense; both come
# from the env (state_space, initial_state_space), nothing here is specific to them.
ModifiedReacher-v0:
  n_timesteps: !!float 2.5e5
  policy: "MlpPolicy"
  learning_rate: !!float 3e-4
  batch_size: 256
  n_particles: 100         # K
  resample_every: 2        # filter resampling every 2 steps
  proposer_fraction: 0.3   # (K - K') / K
  top_m: 3                 # M
  n_trajectories: 10       # N
  planning_horizon: 1      # H
  planner_resample_every: 1
  gamma: 0.95
  tau: 0.005
  buffer_size: 100000
  learning_starts: 1000    # 20 episodes of random actions
  train_freq: 1
  gradient_steps: 1
  # An unbiased subsample of 16 + 16 of the K + K negatives in Z's loss (speed, as for the floor: docs/results.md).
  discriminator_negatives: 16

# Column B: 3-D light-dark (LightDark3D-v0, Dict observation: 64x64 image + velocity and orientation). The paper
# trains for 2,000 episodes of at most 200 steps (n_timesteps = 400,000, an upper bound). Network sizes from the
# paper's Table "Network details" (REFERENCE.md section 4): one image encoder (Conv 16-32, pool, Conv 64, dropout,
# FC 64) shared by Z and P, a 2-layer LSTM of 64, 128-wide heads. The replay buffer stores images as uint8: 50,000
# transitions hold 1.2 GB of images (o and o'), 100,000 hold 2.5 GB.
# Where the paper is silent, three choices that make the reward learnable (docs/results.md, light-dark "Session 16"):
# gamma 0.99 (the +100 sixty steps away is worth 55, not 5 at 0.95), 20,000 random steps first (~10 goals) kept for
# the whole run by a 100,000-transition buffer, and sin/cos features of the state for T, Q and pi (as the floor's
# entry): with the state given, DualSMC then finds the goal in every seed tried, ahead of SAC; column B as the paper
# (gamma 0.95, 2,000 random steps, no features) learned to stay on its platform.
# image_last_stride=1: the encoder those runs were measured with (5x5x64 features before the FC layer); the paper's
# table gives stride 2 for the third convolution too (3x3x64, the policy's default), not yet measured here.
LightDark3D-v0:
  n_timesteps: !!float 4e5
  policy: "MultiInputPolicy"
  learning_rate: !!float 3e-4
  batch_size: 128
  n_particles: 100         # K
  resample_every: 3        # filter resampling every 3 steps
  proposer_fraction: 0.3   # (K - K') / K
  top_m: 3                 # M
  n_trajectories: 10       # N
  planning_horizon: 10     # H
  planner_resample_every: 1
  gamma: 0.99
  tau: 0.005
  buffer_size: 100000
  learning_starts: 20000   # ~230 episodes of random actions
  train_freq: 1
  gradient_steps: 1
  discriminator_negatives: 16
  policy_kwargs: "dict(net_arch=dict(observation_head=[128, 128, 128], proposer_head=[128, 128, 128], transition=[128, 128, 128], critic=[128, 128], actor=[128, 128]), image_feature_dim=64, image_last_stride=1, lstm_hidden_size=64, lstm_layers=2, proposer_noise_dim=64, state_fourier_frequencies=5, fourier_networks=('transition_model', 'critic', 'actor'))"
