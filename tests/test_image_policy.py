"""DualSMC on image observations (LightDark3D-v0's Dict of a 64x64 image and a vector), on downscaled images."""

import dualsmc_envs  # noqa: F401  (registers LightDark3D-v0)
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.buffers import BeliefDictReplayBuffer
from sb3_dualsmc.common.evaluation import evaluate_pomdp
from sb3_dualsmc.common.networks import ImageEncoder

TINY_IMAGE = {
    "n_particles": 12,
    "top_m": 2,
    "n_trajectories": 3,
    "planning_horizon": 2,
    "planner_resample_every": 1,
    "resample_every": 1,  # resample (and propose) at every step
    "buffer_size": 300,
    "learning_starts": 20,
    "batch_size": 8,
    "discriminator_negatives": 4,
    "policy_kwargs": {
        "net_arch": [16],
        "image_feature_dim": 8,
        "lstm_hidden_size": 8,
        "lstm_layers": 1,
        "proposer_noise_dim": 4,
    },
}


class Downscaled(gym.ObservationWrapper):
    """LightDark3D-v0 with every second pixel of its image (32x32, the smallest size the paper's encoder takes)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        image = env.observation_space["image"]
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (image.shape[0], 32, 32), dtype=np.uint8),
                "vector": env.observation_space["vector"],
            }
        )

    def observation(self, obs):
        return {"image": np.ascontiguousarray(obs["image"][:, ::2, ::2]), "vector": obs["vector"]}


def small_env(max_steps: int = 200) -> gym.Env:
    return Downscaled(gym.make("LightDark3D-v0", max_episode_steps=max_steps))


def image_model(seed: int = 0, **overrides) -> DualSMC:
    return DualSMC("MultiInputPolicy", small_env(), seed=seed, **{**TINY_IMAGE, **overrides})


@pytest.fixture(scope="module")
def trained() -> DualSMC:
    model = image_model()
    model.learn(60)
    return model


def count_calls(module: th.nn.Module) -> list[int]:
    calls: list[int] = []
    module.register_forward_hook(lambda _m, inputs, _out: calls.append(inputs[0].shape[0]))
    return calls


def test_dualsmc_learns_on_images_and_stores_them_as_uint8(trained: DualSMC) -> None:
    buffer = trained.replay_buffer
    assert isinstance(buffer, BeliefDictReplayBuffer)
    assert buffer.observations["image"].dtype == np.uint8 and buffer.observations["image"].shape[-3:] == (3, 32, 32)
    assert buffer.pos == 60 and buffer.observations["image"][:60].any()  # real rendered frames
    running = buffer.dones[:59, 0] == 0  # within an episode (a trap or the goal ends one), s' of one is s of the next
    np.testing.assert_allclose(buffer.next_states[:59][running], buffer.states[1:60][running])
    assert trained.state_space.shape == (5,) and buffer.particles.shape[-2:] == (12, 5)
    for name in ("observation_loss", "proposer_loss", "transition_loss", "critic_loss", "actor_loss"):
        assert np.isfinite(trained.logger.name_to_value[f"train/{name}"])


def test_z_and_p_share_one_image_encoder_that_only_z_trains(trained: DualSMC) -> None:
    policy = trained.policy
    encoder = policy.image_encoder
    assert isinstance(encoder, ImageEncoder)
    assert policy.observation_model.encoder.image_encoder is encoder
    assert policy.proposer.encoder.image_encoder is encoder
    # the optimizer holds each shared parameter once
    ids = [id(p) for group in policy.optimizer.param_groups for p in group["params"]]
    assert len(ids) == len(set(ids)) and all(id(p) in ids for p in encoder.parameters())
    # P's loss sends no gradient into the shared encoder; Z's does
    data = trained.replay_buffer.sample(4)
    encoder.zero_grad(set_to_none=True)
    trained.policy.proposer(data.observations, 3).sum().backward()
    assert all(p.grad is None for p in encoder.parameters())
    features, _ = policy.observation_model.encode(data.observations, (data.hidden_h, data.hidden_c))
    features.sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


def test_the_image_is_encoded_once_per_observation_not_once_per_particle(trained: DualSMC) -> None:
    calls = count_calls(trained.policy.image_encoder)
    env = small_env()
    obs, _ = env.reset(seed=1)
    batch = {key: np.stack([value, value]) for key, value in obs.items()}
    trained.predict(batch)  # weighting and resampling (with proposals) at this step
    assert calls == [2]  # one call, one row per environment (12 particles, 3 proposals each)
    calls.clear()
    trained.train(1, 8)
    assert calls == [8]  # one call for Z and P together on the batch of 8 transitions


def test_save_load_gives_the_same_deterministic_actions(trained: DualSMC, tmp_path) -> None:
    obs, _ = small_env().reset(seed=2)
    action, state = trained.predict(obs, deterministic=True)
    trained.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip", buffer_size=1)
    assert loaded.policy.proposer.encoder.image_encoder is loaded.policy.image_encoder  # still shared
    again, state_again = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(again, action)
    np.testing.assert_allclose(state_again[0], state[0])


def test_a_dict_observation_with_wrong_keys_or_shapes_is_refused(trained: DualSMC) -> None:
    obs, _ = small_env().reset(seed=3)
    with pytest.raises(TypeError, match="keys"):
        trained.predict({"image": obs["image"]})
    with pytest.raises(ValueError, match="shape"):
        trained.predict({"image": obs["image"][:, :16], "vector": obs["vector"]})
    with pytest.raises(ValueError, match="NaN"):
        trained.predict({"image": obs["image"], "vector": np.full(3, np.nan, dtype=np.float32)})
    with pytest.raises(ValueError, match=r"one \(C, H, W\) image"):
        DualSMC("MultiInputPolicy", FlatImageEnv())
    with pytest.raises(ValueError, match="observed_state_dims needs a flat Box observation"):
        image_model(observed_state_dims=((0, 0),))


class FlatImageEnv(gym.Env):
    """A Dict observation with two images: not a layout DualSMCPolicy takes."""

    observation_space = spaces.Dict(
        {"a": spaces.Box(0, 255, (3, 32, 32), np.uint8), "b": spaces.Box(0, 255, (3, 32, 32), np.uint8)}
    )
    action_space = spaces.Box(-1, 1, (1,), np.float32)
    state_space = spaces.Box(-1, 1, (2,), np.float32)


def test_a_light_dark_episode_is_recorded_and_drawn(trained: DualSMC, tmp_path) -> None:
    from sb3_dualsmc.common.plotting import plot_light_dark_episode, record_episode

    record = record_episode(trained, lambda: small_env(max_steps=6), seed=4)
    assert record["length"] == len(record["observations"]) <= 6
    assert record["observations"][0]["image"].shape == (3, 32, 32) and record["particles"][0].shape == (12, 5)
    path = plot_light_dark_episode(record, tmp_path / "episode.png", n_frames=3)
    assert path.stat().st_size > 20_000


def test_the_held_out_protocol_evaluates_a_model_on_dict_observations(trained: DualSMC) -> None:
    result = evaluate_pomdp(trained, lambda: small_env(max_steps=15), n_episodes=3, batch_size=2)
    assert len(result.episode_lengths) == 3 and all(1 <= n <= 15 for n in result.episode_lengths)
    # the belief mean after each observation against info["state"] (5-D): a finite RMSE per step
    assert result.rmse_per_step is not None and len(result.rmse_per_step) == max(result.episode_lengths)
    assert np.all(np.isfinite(result.rmse_per_step)) and result.mean_rmse > 0


def test_the_image_encoder_has_the_papers_strides() -> None:
    # Table "Network details": 3x3 convolutions of 16, 32 (stride 2), max-pool 2, 64 (stride 2): a 64x64 image -> 3x3x64
    encoder = ImageEncoder((3, 64, 64))
    strides = [conv.stride for conv in encoder.convs if isinstance(conv, th.nn.Conv2d)]
    assert strides == [(2, 2)] * 3
    assert encoder.fc[0].in_features == 3 * 3 * 64
    assert ImageEncoder((3, 64, 64), last_stride=1).fc[0].in_features == 5 * 5 * 64  # the light-dark zoo entry's
    assert encoder(th.zeros(2, 3, 64, 64, dtype=th.uint8)).shape == (2, 64)


def test_a_checkpoint_from_before_image_last_stride_loads_with_its_stride_1_encoder(tmp_path) -> None:
    kwargs = {**TINY_IMAGE, "policy_kwargs": {**TINY_IMAGE["policy_kwargs"], "image_last_stride": 1}, "buffer_size": 10}
    old = DualSMC("MultiInputPolicy", gym.make("LightDark3D-v0"), seed=0, **kwargs)  # 64x64 images: 5x5x64 features
    del old.policy_kwargs["image_last_stride"]  # saved as the sessions 9-18 code saved it
    old.save(tmp_path / "old.zip")
    loaded = DualSMC.load(tmp_path / "old.zip", buffer_size=10)
    assert loaded.policy_kwargs["image_last_stride"] == 1 and loaded.policy.image_encoder.fc[0].in_features == 5 * 5 * 64
    obs = gym.make("LightDark3D-v0").reset(seed=0)[0]
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], old.predict(obs, deterministic=True)[0])


def test_deterministic_actions_on_images_do_not_depend_on_the_env_beside_it() -> None:
    # resampling every 2 steps, env 1 restarting at step 1: at step 2 only env 0 resamples, drawing its proposals
    # from its own generator on its own image (the shared image feature is not reused for the subset)
    model = image_model(resample_every=2)
    envs = [small_env() for _ in range(2)]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, (4, 5), strict=True)]
    alone, batch_state = [None, None], None
    for step in range(3):
        starts = np.array([step == 0, step in (0, 1)])
        stacked = {key: np.stack([o[key] for o in obs]) for key in obs[0]}
        actions, batch_state = model.predict(stacked, state=batch_state, episode_start=starts, deterministic=True)
        for e in range(2):
            single = {key: value[None] for key, value in obs[e].items()}
            action_e, alone[e] = model.predict(single, state=alone[e], episode_start=starts[e : e + 1], deterministic=True)
            np.testing.assert_allclose(actions[e], action_e[0], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(batch_state[0][e], alone[e][0][0], rtol=1e-5, atol=1e-6)
        obs = [env.step(a)[0] for env, a in zip(envs, actions, strict=True)]
