"""The tiny DualSMC configuration the algorithm tests share (small networks, few particles and trajectories)."""

TINY_POLICY_KWARGS = {
    "net_arch": [16],
    "observation_feature_dim": 8,
    "lstm_hidden_size": 8,
    "lstm_layers": 1,
    "proposer_feature_dim": 8,
    "proposer_noise_dim": 4,
}

TINY = {
    "n_particles": 16,
    "top_m": 2,
    "n_trajectories": 4,
    "planning_horizon": 2,
    "planner_resample_every": 1,
    "resample_every": 2,
    "buffer_size": 2000,
    "learning_starts": 20,
    "batch_size": 16,
    "policy_kwargs": TINY_POLICY_KWARGS,
}


def tiny_model(env="FloorPositioning-v0", seed: int = 0, **overrides):
    """DualSMC with the tiny configuration on ``env`` (an id or an env), ``overrides`` taking precedence."""
    from sb3_dualsmc import DualSMC

    return DualSMC("MlpPolicy", env, seed=seed, **{**TINY, **overrides})
