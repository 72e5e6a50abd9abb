"""The DualSMC algorithm class: learning, the belief across steps and episodes, predict, save/load and bad input."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from tiny import TINY, tiny_model

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.buffers import BeliefReplayBuffer

ENV_ID = "FloorPositioning-v0"


def short_episodes(n_envs: int = 1, steps: int = 12, vec_env_cls=DummyVecEnv):
    """The floor domain with episodes truncated after ``steps`` steps."""
    # "module:Env-v0" makes Gymnasium import the module (which registers the env) in fresh subprocesses too
    kwargs = {"max_episode_steps": steps}
    return make_vec_env(f"dualsmc_envs:{ENV_ID}", n_envs=n_envs, seed=0, vec_env_cls=vec_env_cls, env_kwargs=kwargs)


def in_start_region(states: np.ndarray) -> np.ndarray:
    x, y = states[..., 0], states[..., 1]
    in_band = ((y >= 0.1) & (y <= 0.4)) | ((y >= 0.6) & (y <= 0.9))
    return (x >= 0.8) & (x <= 1.2) & in_band


@pytest.mark.parametrize("n_envs", [1, 2])
def test_learn_fills_the_belief_buffer_with_true_states_and_trains(n_envs: int) -> None:
    env = short_episodes(n_envs, steps=200)
    model = tiny_model(env)
    model.learn(60)
    buffer = model.replay_buffer
    assert isinstance(buffer, BeliefReplayBuffer)
    n = buffer.pos
    assert n == 60 // n_envs
    assert model._n_updates > 0
    # the true state of every transition lies in the building, and consecutive transitions chain s' -> s
    states, next_states = buffer.states[:n], buffer.next_states[:n]
    assert np.all((states[..., 0] >= 0) & (states[..., 0] <= 2) & (states[..., 1] >= 0) & (states[..., 1] <= 1))
    np.testing.assert_allclose(next_states[:-1], states[1:])
    # the true state matches the environment's
    np.testing.assert_allclose(model._last_states, np.stack(env.get_attr("state")))
    # the belief fields hold normalised top-M weights (sorted) and a mean inside the particles' hull
    assert np.all(np.diff(buffer.top_weights[:n], axis=-1) <= 1e-7)
    assert np.all(buffer.top_weights[:n].sum(-1) <= 1 + 1e-5)
    assert np.all(buffer.belief_mean[:n] >= buffer.particles[:n].min(axis=2) - 1e-5)
    for name in ("transition_loss", "observation_loss", "critic_loss", "actor_loss", "proposer_loss"):
        assert np.isfinite(model.logger.name_to_value[f"train/{name}"])


def test_learn_with_subprocess_envs() -> None:
    env = short_episodes(2, steps=15, vec_env_cls=SubprocVecEnv)
    try:
        model = tiny_model(env)
        model.learn(40)
        assert model.replay_buffer.pos == 20
        assert np.all(model.replay_buffer.dones[:20].sum(0) >= 1)  # both envs finished an episode
    finally:
        env.close()


def test_belief_restarts_from_the_prior_at_every_episode_start() -> None:
    env = short_episodes(1, steps=10)
    model = tiny_model(env, learning_starts=0)
    model.learn(30)
    buffer = model.replay_buffer
    dones = buffer.dones[:30, 0].astype(bool)
    assert dones.sum() == 3
    first_steps = np.concatenate([[0], np.flatnonzero(dones)[:-1] + 1])
    later_steps = np.setdiff1d(np.arange(30), first_steps)
    # the first step of each episode weighs particles freshly drawn from the start distribution, with a zero LSTM
    assert np.all(in_start_region(buffer.particles[first_steps, 0]))
    assert np.all(buffer.hidden_h[first_steps] == 0) and np.all(buffer.hidden_c[first_steps] == 0)
    assert np.all(np.abs(buffer.hidden_h[later_steps]).sum(axis=(-1, -2)) > 0)
    # after the last episode ended, the live belief was restarted too
    assert int(model._belief.steps[0]) == 0
    assert bool(in_start_region(model._belief.particles[0].numpy()).all())


def test_predict_carries_the_belief_in_state() -> None:
    model = tiny_model()
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=3)
    action, state = model.predict(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    particles, log_weights, h, c, steps = state
    assert particles.shape == (1, 16, 2) and log_weights.shape == (1, 16) and h.shape == c.shape == (1, 1, 8)
    np.testing.assert_allclose(np.exp(log_weights).sum(-1), 1.0, rtol=1e-5)
    assert steps.tolist() == [1]
    obs, *_ = env.step(action)
    _, state2 = model.predict(obs, state=state, episode_start=np.array([False]))
    assert state2[4].tolist() == [2]
    # an episode start throws the belief away and starts from the prior again
    _, state3 = model.predict(obs, state=state2, episode_start=np.array([True]))
    assert state3[4].tolist() == [1]
    # vectorised observations
    actions, state4 = model.predict(np.stack([obs, obs, obs]))
    assert actions.shape == (3, 2) and state4[0].shape == (3, 16, 2)


def test_deterministic_predict_is_a_function_of_observation_and_state() -> None:
    model = tiny_model()
    obs = gym.make(ENV_ID).reset(seed=1)[0]
    a1, s1 = model.predict(obs, deterministic=True)
    a2, s2 = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(s1[0], s2[0])
    a3, _ = model.predict(obs, deterministic=False)
    a4, _ = model.predict(obs, deterministic=False)
    assert not np.array_equal(a3, a4)


def test_deterministic_predict_draws_fresh_noise_at_each_step_of_an_episode() -> None:
    model = tiny_model(resample_every=1)  # every step from a state then makes the same draws before the transition
    transition = model.particle_filter.transition
    noise_states = []

    def spy(particles, actions, generator):
        noise_states.append(th.cat(generator.get_state()))  # where the transition noise of this call starts
        return transition(particles, actions, generator)

    model.particle_filter.transition = spy
    obs = gym.make(ENV_ID).reset(seed=1)[0]
    _, state = model.predict(obs, deterministic=True)
    _, state2 = model.predict(obs, state=state, deterministic=True)
    model.predict(obs, state=state2, deterministic=True)
    # successive steps: different draws for the particles' transition noise (a slot's noise must not repeat)
    assert len(noise_states) == 3
    assert not th.equal(noise_states[1], noise_states[2])
    assert not th.equal(noise_states[0], noise_states[1])
    # and still a function of (observation, state): the same call again draws the same noise
    model.predict(obs, state=state, deterministic=True)
    assert th.equal(noise_states[3], noise_states[1])
    # a new episode starts from the same draws as the first step
    model.predict(obs, state=state2, episode_start=np.array([True]), deterministic=True)
    assert th.equal(noise_states[4], noise_states[0])


@pytest.mark.parametrize(
    "variant",
    [
        {},
        {"planner": "smcp"},
        {"planner": "pi_smcp"},
        {"filter_type": "lstm"},
        {"proposer_decay": 0.9, "resample_jitter": 0.5, "resampling": "systematic", "planning_horizon": 3},
    ],
    ids=["dualsmc", "smcp", "pi_smcp", "lstm", "decay_jitter_systematic"],
)
def test_deterministic_predict_of_an_env_does_not_depend_on_the_envs_beside_it(variant: dict) -> None:
    # each env draws its filter and planner noise from its own generator: batched, an env gets the actions and the
    # belief it gets alone, along an episode and across a restart of another env
    model = tiny_model(**variant)
    envs = [gym.make(ENV_ID) for _ in range(3)]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, (1, 2, 3), strict=True)]
    alone = [None] * 3
    batch_state = None
    for step in range(4):
        starts = np.array([step == 0, step in (0, 1), step == 0])  # env 1 restarts at step 1: it resamples out of phase
        batch_actions, batch_state = model.predict(np.stack(obs), state=batch_state, episode_start=starts, deterministic=True)
        for e in range(3):
            start_e = starts[e : e + 1]
            action_e, alone[e] = model.predict(obs[e][None], state=alone[e], episode_start=start_e, deterministic=True)
            np.testing.assert_allclose(batch_actions[e], action_e[0], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(batch_state[0][e], alone[e][0][0], rtol=1e-5, atol=1e-6)
        obs = [env.step(a)[0] for env, a in zip(envs, batch_actions, strict=True)]
    # and the per-env noise is not one stream shared by the batch: the three envs' beliefs differ from each other
    assert not np.allclose(batch_state[0][0], batch_state[0][2])


@pytest.mark.parametrize(
    "variant",
    [{}, {"planner": "pi_smcp"}, {"proposer_decay": 0.9, "resample_jitter": 0.5, "resampling": "systematic"}],
    ids=["dualsmc", "pi_smcp", "decay_jitter_systematic"],
)
def test_stochastic_predict_on_per_env_generators_does_not_depend_on_the_envs_beside_it(variant: dict) -> None:
    # the caller keeps one generator per env over its episode: batched, an env draws the noise it draws alone, a
    # restarting env gets a fresh generator, and torch's global RNG is not touched
    from sb3_dualsmc.common.generators import EnvGenerators

    model = tiny_model(**variant)
    envs = [gym.make(ENV_ID) for _ in range(3)]
    obs = [env.reset(seed=seed)[0] for env, seed in zip(envs, (1, 2, 3), strict=True)]
    batch_gens = EnvGenerators.seeded([11, 12, 13], "cpu")
    alone_gens = [EnvGenerators.seeded([seed], "cpu") for seed in (11, 12, 13)]
    alone = [None] * 3
    batch_state = None
    th.manual_seed(0)
    rng_before = th.get_rng_state()
    for step in range(4):
        starts = np.array([step == 0, step in (0, 1), step == 0])  # env 1 restarts at step 1, on a new generator
        if step == 1:
            batch_gens.generators[1] = th.Generator().manual_seed(99)
            alone_gens[1] = EnvGenerators.seeded([99], "cpu")
        batch_actions, batch_state = model.predict(
            np.stack(obs), state=batch_state, episode_start=starts, generator=batch_gens
        )
        for e in range(3):
            start_e = starts[e : e + 1]
            action_e, alone[e] = model.predict(obs[e][None], state=alone[e], episode_start=start_e, generator=alone_gens[e])
            np.testing.assert_allclose(batch_actions[e], action_e[0], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(batch_state[0][e], alone[e][0][0], rtol=1e-5, atol=1e-6)
        obs = [env.step(a)[0] for env, a in zip(envs, batch_actions, strict=True)]
    assert th.equal(th.get_rng_state(), rng_before)
    # another seed for env 0 changes env 0's action and leaves the others' as they were
    same, other = (model.predict(np.stack(obs), generator=EnvGenerators.seeded([s0, 12, 13], "cpu"))[0] for s0 in (11, 21))
    assert not np.allclose(same[0], other[0])
    np.testing.assert_allclose(same[1:], other[1:], rtol=1e-5, atol=1e-6)


def test_predict_rejects_a_generator_it_cannot_use() -> None:
    from sb3_dualsmc.common.generators import EnvGenerators

    model = tiny_model()
    obs = np.stack([gym.make(ENV_ID).reset(seed=s)[0] for s in (0, 1)])
    with pytest.raises(ValueError, match="3 generators for a batch of 2 envs"):
        model.predict(obs, generator=EnvGenerators.seeded([1, 2, 3], "cpu"))
    with pytest.raises(ValueError, match="only for stochastic actions"):
        model.predict(obs, deterministic=True, generator=EnvGenerators.seeded([1, 2], "cpu"))
    with pytest.raises(TypeError, match=r"torch\.Generator or an EnvGenerators, got int"):
        model.predict(obs, generator=3)
    # one plain generator for the whole batch is allowed: the same seed gives the same actions
    runs = [model.predict(obs, generator=th.Generator().manual_seed(5))[0] for _ in range(2)]
    np.testing.assert_array_equal(runs[0], runs[1])


def test_recording_plans_leaves_the_per_env_deterministic_draws_as_they_were() -> None:
    # recording draws one more T step per env for the plot, on saved states of every env's generator
    model = tiny_model(planning_horizon=3)
    envs = [gym.make(ENV_ID) for _ in range(2)]
    first_obs = np.stack([env.reset(seed=seed)[0] for env, seed in zip(envs, (6, 7), strict=True)])
    runs = []
    for record in (False, True):
        model.record_plans = record
        obs, state, actions = first_obs, None, []
        for _ in range(3):
            action, state = model.predict(obs, state=state, deterministic=True)
            actions.append(action)
            obs = obs + 0.01  # the same observations in both runs
        runs.append(np.stack(actions))
    assert model.last_plan.trajectories is not None
    np.testing.assert_array_equal(runs[0], runs[1])


def test_save_load_gives_the_same_deterministic_predictions(tmp_path) -> None:
    model = tiny_model()
    model.learn(60)
    obs = gym.make(ENV_ID).reset(seed=5)[0]
    before, state = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    after, state_after = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(before, after, atol=1e-6)
    np.testing.assert_allclose(state[0], state_after[0], atol=1e-6)
    # the target critic, the learned entropy coefficient and every optimizer come back too
    for p, q in zip(model.policy.critic_target.parameters(), loaded.policy.critic_target.parameters(), strict=True):
        assert th.equal(p, q)
    assert th.allclose(model.log_ent_coef, loaded.log_ent_coef)
    assert not th.allclose(model.log_ent_coef, th.zeros(1))
    assert loaded.policy.optimizer.state_dict()["state"], "the Adam moments were not restored"
    for a, b in zip(
        model.policy.optimizer.state_dict()["state"].values(),
        loaded.policy.optimizer.state_dict()["state"].values(),
        strict=True,
    ):
        assert th.equal(a["exp_avg"], b["exp_avg"])
    # and a loaded model keeps learning
    loaded.set_env(make_vec_env(ENV_ID, n_envs=1, seed=1))
    loaded.learn(30)
    assert loaded._n_updates > model._n_updates


def test_same_seed_reproduces_the_run() -> None:
    runs = []
    for _ in range(2):
        model = tiny_model(seed=7)
        model.learn(50)
        runs.append(model)
    a, b = (r.replay_buffer for r in runs)
    np.testing.assert_array_equal(a.observations[:50], b.observations[:50])
    np.testing.assert_array_equal(a.particles[:50], b.particles[:50])
    for p, q in zip(runs[0].policy.parameters(), runs[1].policy.parameters(), strict=True):
        assert th.equal(p, q)
    other = tiny_model(seed=8)
    other.learn(50)
    assert not np.array_equal(a.observations[:50], other.replay_buffer.observations[:50])


def test_evaluate_policy_and_eval_callback_use_the_belief(tmp_path) -> None:
    model = tiny_model()
    eval_env = short_episodes(1, steps=15)
    rewards, lengths = evaluate_policy(model, eval_env, n_eval_episodes=3, return_episode_rewards=True)
    assert len(rewards) == 3 and all(length == 15 or r > 0 for r, length in zip(rewards, lengths, strict=True))
    callback = EvalCallback(
        eval_env, n_eval_episodes=2, eval_freq=25, best_model_save_path=str(tmp_path), log_path=str(tmp_path), verbose=0
    )
    model.learn(50, callback=callback)
    assert len(callback.evaluations_timesteps) == 2
    assert (tmp_path / "best_model.zip").exists()


def test_degenerate_weights_fall_back_to_uniform_and_are_counted(monkeypatch) -> None:
    model = tiny_model()
    obs = gym.make(ENV_ID).reset(seed=0)[0]

    def nan_logits(features: th.Tensor, states: th.Tensor) -> th.Tensor:
        return th.full(states.shape[:2], float("nan"))

    monkeypatch.setattr(model.policy.observation_model, "logits", nan_logits)
    action, state = model.predict(obs)
    assert np.all(np.isfinite(action))
    assert model.n_degenerate_weights == 1
    np.testing.assert_allclose(state[1], np.full((1, 16), -np.log(16)), rtol=1e-5)


def test_every_weighting_of_learn_counts_its_degenerate_weights(monkeypatch) -> None:
    model = tiny_model(short_episodes(n_envs=2, steps=5), learning_starts=1000)

    def nan_logits(features: th.Tensor, states: th.Tensor) -> th.Tensor:
        return th.full(states.shape[:2], float("nan"))

    monkeypatch.setattr(model.policy.observation_model, "logits", nan_logits)
    model.learn(20)  # 10 steps of 2 envs: o_0 of both, o_1 … o_10 of both, and o_0 of the 2 × 2 new episodes
    assert model.n_degenerate_weights == 2 + 20 + 4


def test_the_first_belief_of_learn_is_weighted_in_evaluation_mode(monkeypatch) -> None:
    model = tiny_model(learning_starts=1000)
    model.policy.set_training_mode(True)  # as after a gradient step
    modes = []
    update = model.particle_filter.update

    def spy(belief, obs):
        modes.append(model.policy.observation_model.training)
        return update(belief, obs)

    monkeypatch.setattr(model.particle_filter, "update", spy)
    model.learn(3)
    assert len(modes) == 4 and not any(modes)


# --- bad input ---------------------------------------------------------------------------------------------------
def test_wrong_observation_shape_or_dtype_is_refused() -> None:
    model = tiny_model()
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros(3, dtype=np.float32))
    with pytest.raises(TypeError, match="dtype"):
        model.predict(np.array(["a", "b", "c", "d"]))
    with pytest.raises(ValueError, match="NaN"):
        model.predict(np.array([0.1, np.nan, 0.2, 0.3], dtype=np.float32))


def test_a_nan_in_the_belief_state_is_refused() -> None:
    model = tiny_model()
    obs = np.zeros(4, dtype=np.float32)
    _, state = model.predict(obs)
    particles = state[0].copy()
    particles[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN in the belief"):
        model.predict(obs, state=(particles, *state[1:]))
    with pytest.raises(ValueError, match="shape"):
        model.predict(obs, state=(state[0][:, :5], *state[1:]))
    particles[0, 3, 1] = np.inf
    with pytest.raises(ValueError, match="inf in the belief state field 'particles'"):
        model.predict(obs, state=(particles, *state[1:]))
    log_weights = state[1].copy()
    log_weights[0, :3] = -np.inf  # zero-weight particles are a valid belief
    model.predict(obs, state=(state[0], log_weights, *state[2:]))
    log_weights[0, 0] = np.inf
    with pytest.raises(ValueError, match="inf in the belief state field 'log_weights'"):
        model.predict(obs, state=(state[0], log_weights, *state[2:]))
    for steps in (np.array([-1]), np.array([1.5])):
        with pytest.raises(ValueError, match="filter steps"):
            model.predict(obs, state=(*state[:-1], steps), deterministic=True)


def test_policy_kwargs_cannot_override_what_dualsmc_sets_itself() -> None:
    with pytest.raises(ValueError, match=r"policy_kwargs\['top_m'\].*pass top_m="):
        tiny_model(policy_kwargs={**TINY["policy_kwargs"], "top_m": 3})


class NoStateInfo(gym.Wrapper):
    """The floor domain with the true state removed from info."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, {k: v for k, v in info.items() if k != "state"}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {k: v for k, v in info.items() if k != "state"}


def test_an_env_without_the_true_state_in_info_is_refused() -> None:
    model = tiny_model(NoStateInfo(gym.make(ENV_ID)))
    with pytest.raises(ValueError, match=r"info\['state'\]"):
        model.learn(10)


class WrongStateInfo(NoStateInfo):
    """The floor domain reporting a state of the wrong size (3 values for a 2-D state), or NaN, in info."""

    def __init__(self, env: gym.Env, state: list[float]) -> None:
        super().__init__(env)
        self.bad_state = state

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        return obs, {**info, "state": np.array(self.bad_state, dtype=np.float32)}


@pytest.mark.parametrize("state", [[0.5, 0.2, 0.1], [0.5, float("nan")]])
def test_an_info_state_of_the_wrong_size_or_not_finite_is_refused(state) -> None:
    model = tiny_model(WrongStateInfo(gym.make(ENV_ID), state))
    with pytest.raises(ValueError, match=r"reset info\['state'\] must hold 2 finite values"):
        model.learn(10)


def test_observed_state_dims_refuse_normalised_observations() -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(DummyVecEnv([lambda: gym.make(ENV_ID)]), norm_obs=True, norm_reward=False)
    model = tiny_model(env, observed_state_dims=((0, 0),))
    with pytest.raises(ValueError, match="VecNormalize"):
        model.learn(10)
    env = VecNormalize(DummyVecEnv([lambda: gym.make(ENV_ID)]), norm_obs=False, norm_reward=True)
    tiny_model(env, observed_state_dims=((0, 0),)).learn(10)  # raw observations: fine


class NoStateSpace(gym.Env):
    observation_space = spaces.Box(-1, 1, (4,), np.float32)
    action_space = spaces.Box(-1, 1, (2,), np.float32)


class DiscreteActions(NoStateSpace):
    action_space = spaces.Discrete(3)
    state_space = spaces.Box(0, 1, (2,), np.float32)


def test_an_env_without_a_state_space_or_with_discrete_actions_is_refused() -> None:
    with pytest.raises(ValueError, match="state_space"):
        tiny_model(NoStateSpace())
    with pytest.raises(ValueError, match="Box"):
        tiny_model(DiscreteActions())


class HiddenStateSpace(gym.Wrapper):
    """The floor domain without its ``state_space`` attributes (the true state still in info)."""

    state_space = None
    initial_state_space = None


def test_a_model_given_its_state_space_explicitly_loads_with_its_env(tmp_path) -> None:
    with pytest.raises(ValueError, match="state_space"):
        tiny_model(HiddenStateSpace(gym.make(ENV_ID)))
    space = spaces.Box(np.zeros(2, np.float32), np.array([2.0, 1.0], np.float32))
    model = tiny_model(HiddenStateSpace(gym.make(ENV_ID)), state_space=space)
    model.learn(30)
    model.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip", env=HiddenStateSpace(gym.make(ENV_ID)))
    assert loaded.state_space == space
    obs = gym.make(ENV_ID).reset(seed=3)[0]
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.learn(10)  # and it trains on


@pytest.mark.parametrize("wrapper", ["normalize", "frame_stack"])
def test_learn_reads_the_true_state_through_vec_env_wrappers(wrapper: str) -> None:
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

    base = short_episodes(2, steps=8)
    env = VecNormalize(base) if wrapper == "normalize" else VecFrameStack(base, n_stack=2)
    model = tiny_model(env)
    model.learn(40)  # 20 steps of 2 envs: episode ends (reset infos) included
    np.testing.assert_allclose(model._last_states, np.stack(base.get_attr("state")))
    buffer = model.replay_buffer
    np.testing.assert_allclose(
        buffer.next_states[: buffer.pos - 1][~buffer.dones[: buffer.pos - 1].astype(bool)],
        buffer.states[1 : buffer.pos][~buffer.dones[: buffer.pos - 1].astype(bool)],
    )


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"top_m": 20}, "top_m"),
        ({"proposer_fraction": 1.5}, "proposer_fraction"),
        ({"planning_horizon": 0}, "planning_horizon"),
        ({"n_trajectories": 0}, "n_trajectories"),
        ({"n_particles": 0}, "n_particles"),
        ({"resample_every": 0}, "resample_every"),
        ({"resampling": "stratified-ish"}, "resampling"),
        ({"planner_entropy_coef": -1.0}, "planner_entropy_coef"),
        ({"exploration_episodes": 1.5}, "exploration_episodes"),
        ({"n_steps": 0}, "n_steps"),
        ({"parallel_update": "yes"}, "parallel_update"),
        ({"static_state_dims": (2,)}, "static_state_dims"),
        ({"static_state_dims": (0, 0)}, "static_state_dims"),
        ({"discriminator_uniform_negatives": -1}, "discriminator_uniform_negatives"),
        ({"state_space": spaces.Box(-np.inf, np.inf, (2,)), "discriminator_uniform_negatives": 4}, "bounded state space"),
        ({"policy_kwargs": {"net_arch": {"critc": [8]}}}, "net_arch"),
    ],
)
def test_invalid_hyperparameters_are_refused(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        tiny_model(**overrides)


def test_a_frozen_network_passes_gradients_to_its_inputs_only() -> None:
    from sb3_dualsmc.common.networks import frozen_call

    net = th.nn.Sequential(th.nn.Linear(3, 4), th.nn.ReLU(), th.nn.Linear(4, 1))
    x = th.randn(5, 3, requires_grad=True)
    frozen_call(net, x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert all(p.grad is None for p in net.parameters())
    th.testing.assert_close(frozen_call(net, x), net(x))


def test_one_gradient_step_trains_every_network_and_polyak_averages_the_target() -> None:
    model = tiny_model(learning_starts=40)
    model.learn(41)  # fills the buffer; one update has run
    policy = model.policy
    before = {name: p.detach().clone() for name, p in policy.named_parameters()}
    target_before = [p.detach().clone() for p in policy.critic_target.parameters()]
    model.train(1, 16)
    for module_name in ("observation_model", "proposer", "transition_model", "critic", "actor"):
        changed = [
            not th.equal(p, before[name]) for name, p in policy.named_parameters() if name.startswith(module_name + ".")
        ]
        assert changed and all(changed), f"{module_name} was not (fully) updated"
    tau = model.tau
    pairs = zip(policy.critic_target.parameters(), target_before, policy.critic.parameters(), strict=True)
    for p_new, p_target, p_critic in pairs:
        th.testing.assert_close(p_new, (1 - tau) * p_target + tau * p_critic)


def test_the_proposers_loss_trains_the_proposer_only_and_z_s_loss_z_only() -> None:
    """P's loss is scored by Z (eq. 2) but its gradient reaches P's parameters alone; Z's loss never reaches P (one
    pass of Z's head per loss; the shared pass gives the same gradients: test_shared_proposal_pass.py)."""
    model = tiny_model(learning_starts=40, shared_proposal_pass=False)
    model.learn(41)
    policy = model.policy
    z_term, p_term = model._filter_losses(model.replay_buffer.sample(16), {})
    assert p_term.parameters is not None and {id(p) for p in p_term.parameters} == {
        id(p) for p in policy.proposer.parameters()
    }
    policy.zero_grad(set_to_none=True)
    from sb3_dualsmc.dualsmc.dualsmc import _backward

    _backward(p_term)
    assert all(p.grad is not None for p in policy.proposer.parameters())
    assert all(p.grad is None for p in policy.observation_model.parameters())
    policy.zero_grad(set_to_none=True)
    _backward(z_term)
    assert all(p.grad is None for p in policy.proposer.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.observation_model.parameters())


def test_the_parallel_update_is_the_same_update_as_on_one_thread() -> None:
    """Z's loss on the calling thread and the others on a worker give exactly the one-thread parameters."""
    threads = th.get_num_threads()
    th.set_num_threads(1)  # the same kernels in both modes, so that the comparison can be exact
    try:
        models, pools = [], []

        class Pool(BaseCallback):  # whether the update ran on a worker thread (learn ends it when it returns)
            def _on_step(self) -> bool:
                pools.append((self.model.parallel_update, self.model._update_pool is not None))
                return True

        for parallel in (False, True):
            model = tiny_model(learning_starts=30, parallel_update=parallel, seed=3)
            model.learn(60, callback=Pool())
            models.append(model)
        assert (True, True) in pools and (False, True) not in pools
        for serial, parallel in zip(models[0].policy.parameters(), models[1].policy.parameters(), strict=True):
            assert th.equal(serial, parallel)
        assert (
            models[0].logger.name_to_value["train/observation_loss"]
            == models[1].logger.name_to_value["train/observation_loss"]
        )
    finally:
        th.set_num_threads(threads)


def test_learn_shares_the_torch_threads_out_with_the_parallel_update_and_restores_them() -> None:
    seen: list[int] = []

    class Threads(BaseCallback):
        def _on_step(self) -> bool:
            seen.append(th.get_num_threads())
            return True

    threads = th.get_num_threads()
    th.set_num_threads(4)
    try:
        tiny_model(short_episodes(n_envs=2), learning_starts=10, parallel_update="auto").learn(20, callback=Threads())
        assert set(seen) == {2} and th.get_num_threads() == 4
        seen.clear()
        tiny_model(learning_starts=10, parallel_update="auto").learn(20, callback=Threads())  # one env: serial
        assert set(seen) == {4} and th.get_num_threads() == 4
        th.set_num_threads(1)
        assert tiny_model(short_episodes(n_envs=2), parallel_update="auto")._parallel_threads() is None  # one thread
        assert tiny_model(parallel_update=True)._parallel_threads() == 1
    finally:
        th.set_num_threads(threads)


def test_full_observation_plans_on_the_true_state_and_trains_no_filter() -> None:
    from dualsmc_envs import FullyObserved

    env = make_vec_env(ENV_ID, n_envs=1, seed=0, wrapper_class=FullyObserved)
    model = tiny_model(env, full_observation=True)
    z_before = [p.detach().clone() for p in model.policy.observation_model.parameters()]
    model.learn(60)
    buffer = model.replay_buffer
    # the belief is the true state with certainty
    np.testing.assert_allclose(buffer.belief_mean[:60], buffer.states[:60])
    np.testing.assert_allclose(buffer.top_states[:60], np.repeat(buffer.states[:60, :, None], 2, axis=2))
    np.testing.assert_allclose(buffer.particles[:60, :, 0], buffer.states[:60])
    assert all(th.equal(a, b) for a, b in zip(z_before, model.policy.observation_model.parameters(), strict=True))
    assert "train/observation_loss" not in model.logger.name_to_value
    # predict plans from the observation itself
    model.record_plans = True
    obs = np.array([1.0, 0.3], dtype=np.float32)
    model.predict(obs)
    np.testing.assert_allclose(model.last_summary.mean.numpy(), [obs])
    # a point belief: every trajectory carries that one state through T and Q (not M copies with their own noise)
    np.testing.assert_allclose(model.last_plan.trajectories[0, :, 0].numpy(), np.broadcast_to(obs, (4, 1, 2)))
    with pytest.raises(ValueError, match="FullyObserved"):
        tiny_model(full_observation=True)


@pytest.mark.parametrize(("setting", "expected"), [("auto", None), (1.0, 1.0), (0.0, 0.0)])
def test_the_planner_weighs_log_pi_by_the_learned_entropy_coefficient(monkeypatch, setting, expected) -> None:
    model = tiny_model(planner_entropy_coef=setting)
    with th.no_grad():
        model.log_ent_coef.fill_(np.log(0.03))
    seen = []
    plan = model.planner.plan
    monkeypatch.setattr(model.planner, "plan", lambda *a, **kw: seen.append(float(kw["entropy_coef"])) or plan(*a, **kw))
    model.predict(np.zeros(4, dtype=np.float32))
    assert seen == [pytest.approx(0.03 if expected is None else expected)]


def test_action_noise_perturbs_the_executed_action_while_learning_but_never_predict(monkeypatch) -> None:
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    from sb3_dualsmc.common.planner import PlanResult

    noise = OrnsteinUhlenbeckActionNoise(mean=np.zeros(2), sigma=0.5 * np.ones(2))
    model = tiny_model(short_episodes(steps=200), learning_starts=0, action_noise=noise)

    def still(summary, deterministic, generator=None, record=False):  # a planner that always says "stay"
        zeros = th.zeros(summary.mean.shape[0], 2)
        return PlanResult(zeros, zeros.unsqueeze(1), th.zeros(summary.mean.shape[0], 1), None, th.zeros(1, dtype=th.long))

    monkeypatch.setattr(model, "_plan", still)
    model.learn(40)
    executed = model.replay_buffer.actions[:40, 0]
    assert np.all(np.abs(executed) <= 1) and np.abs(executed).mean() > 0.05
    # Ornstein-Uhlenbeck noise is temporally correlated: consecutive actions are far closer than independent draws
    assert np.corrcoef(executed[:-1, 0], executed[1:, 0])[0, 1] > 0.5
    action, _ = model.predict(np.zeros(4, dtype=np.float32))
    np.testing.assert_array_equal(action, np.zeros(2))


def test_exploration_episodes_are_acted_at_random_whole_episodes_at_a_time(monkeypatch) -> None:
    from sb3_dualsmc.common.planner import PlanResult

    steps = 10
    model = tiny_model(short_episodes(n_envs=2, steps=steps), learning_starts=0, exploration_episodes=0.5)

    def still(summary, deterministic, generator=None, record=False):  # a planner that always says "stay"
        zeros = th.zeros(summary.mean.shape[0], 2)
        return PlanResult(zeros, zeros.unsqueeze(1), th.zeros(summary.mean.shape[0], 1), None, th.zeros(1, dtype=th.long))

    monkeypatch.setattr(model, "_plan", still)
    model.learn(40 * steps * 2)
    # (episode, step, env): every episode is either planned throughout (all actions 0) or random throughout
    actions = model.replay_buffer.actions[: 40 * steps].reshape(40, steps, 2, 2)
    moving = np.abs(actions).sum(-1) > 0
    random_episode = moving.all(axis=1)
    assert np.all(random_episode | ~moving.any(axis=1))
    assert 0.25 < random_episode.mean() < 0.75  # about half, drawn per env and episode

    never = tiny_model(short_episodes(steps=steps), learning_starts=0)
    monkeypatch.setattr(never, "_plan", still)
    never.learn(5 * steps)
    np.testing.assert_array_equal(never.replay_buffer.actions[: 5 * steps], 0.0)


def test_n_step_targets_reach_the_critic(monkeypatch) -> None:
    model = tiny_model(short_episodes(steps=30), learning_starts=10, n_steps=3, gamma=0.9)
    assert model.replay_buffer.n_steps == 3 and model.replay_buffer.gamma == 0.9
    seen = []
    sample = model.replay_buffer.sample

    def spy(*args, **kwargs):
        data = sample(*args, **kwargs)
        seen.append(data.discounts)
        return data

    monkeypatch.setattr(model.replay_buffer, "sample", spy)
    model.learn(60)
    discounts = th.cat(seen).unique()
    # full 3-step windows (γ³) and windows cut by an episode end or the newest transition (γ, γ²)
    allowed = np.array([0.9, 0.81, 0.729])
    assert np.all(np.isclose(discounts.numpy()[:, None], allowed[None]).any(axis=1))
    assert np.isclose(float(discounts.min()), 0.729)


def test_n_step_windows_stop_where_a_resumed_run_resets_the_episodes(tmp_path) -> None:
    model = tiny_model(short_episodes(steps=200), learning_starts=10, n_steps=3, gamma=0.9)
    model.learn(30)  # one unfinished episode
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    resumed = DualSMC.load(tmp_path / "model.zip", env=short_episodes(steps=200))
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    resumed.learn(10, reset_num_timesteps=False)  # the env restarts: a new episode from transition 30 on
    buffer = resumed.replay_buffer
    assert buffer.pos == 40 and not buffer.dones[:40].any()
    _, last, discounts, _ = buffer._n_step_returns(np.array([27, 28, 29, 30]), np.zeros(4, dtype=int), None)
    # windows from 28 and 29 end at 29, the cut episode's last transition, bootstrapping from its next state
    np.testing.assert_array_equal(last, [29, 29, 29, 32])
    np.testing.assert_allclose(discounts.squeeze(-1), [0.729, 0.81, 0.9, 0.729], rtol=1e-6)
    assert bool(buffer.timeouts[29, 0]) and not bool(buffer._get_samples(np.array([29])).dones)


def test_with_n_step_targets_the_transition_model_still_learns_one_env_step(monkeypatch) -> None:
    model = tiny_model(short_episodes(steps=30), learning_starts=10, n_steps=3, gamma=0.9)
    transition = model.policy.transition_model
    seen = []
    log_prob = transition.log_prob

    def spy(states, actions, next_states):
        seen.append((states.detach().clone(), next_states.detach().clone()))
        return log_prob(states, actions, next_states)

    monkeypatch.setattr(transition, "log_prob", spy)
    model.learn(60)
    assert seen
    buffer = model.replay_buffer
    stored = np.concatenate([buffer.states[: buffer.pos, 0], buffer.next_states[: buffer.pos, 0]], axis=-1)  # (s_t, s_{t+1})
    for states, next_states in seen:
        pairs = th.cat([states, next_states], dim=-1).numpy()
        # every (s, s') T is trained on is one stored env step, not a window's (s_t, s_{t+3})
        distance = np.abs(pairs[:, None] - stored[None]).max(-1).min(-1)
        np.testing.assert_allclose(distance, 0.0, atol=1e-6)


def test_a_checkpoint_with_one_optimizer_group_per_network_still_loads(tmp_path) -> None:
    model = tiny_model()
    model.learn(30)
    params = model.get_parameters()
    optimizer = params["policy.optimizer"]
    indices = optimizer["param_groups"][0]["params"]
    split = [indices[:3], indices[3:7], indices[7:]]  # the old layout: several groups covering the same indices
    optimizer["param_groups"] = [{**optimizer["param_groups"][0], "params": part} for part in split]
    other = tiny_model(seed=1)
    other.set_parameters(params)
    state = other.policy.optimizer.state_dict()
    assert len(state["param_groups"]) == 1 and state["param_groups"][0]["params"] == indices
    for i in indices:
        if i in optimizer["state"]:
            assert th.equal(state["state"][i]["exp_avg"], optimizer["state"][i]["exp_avg"])
    assert all(th.equal(a, b) for a, b in zip(model.policy.parameters(), other.policy.parameters(), strict=True))


def test_the_planners_bfloat16_copies_follow_every_update() -> None:
    model = tiny_model(short_episodes(steps=30), learning_starts=10, mixed_precision=True)
    model.learn(20)
    actor, _, critic = model._planner_networks(True)
    assert actor.net[0].weight.dtype == th.bfloat16 and actor.net[-1].weight.dtype == th.float32  # output layer fp32
    assert critic.weights[0].dtype == th.bfloat16 and critic.weights[-1].dtype == th.float32
    before = actor.net[0].weight.float().clone()
    np.testing.assert_allclose(before, model.policy.actor.net[0].weight.detach(), atol=1e-2)
    model.learn(5, reset_num_timesteps=False)  # five more gradient updates
    actor, _, critic = model._planner_networks(True)
    assert not th.equal(actor.net[0].weight.float(), before)
    np.testing.assert_allclose(actor.net[0].weight.float(), model.policy.actor.net[0].weight.detach(), atol=1e-2)
    # the copies compute what the float32 networks compute, to bfloat16 precision
    states, actions = th.rand(7, 2, 2), th.rand(7, 1, 2) * 2 - 1
    with th.inference_mode(), th.autocast("cpu", dtype=th.bfloat16):
        q_copy = critic.min_q(states, actions)
    with th.inference_mode():
        q_fp32 = model.policy.critic.min_q(states, actions)
    assert q_copy.dtype == th.float32
    np.testing.assert_allclose(q_copy, q_fp32, atol=0.05)
    # the float32 path hands the planner the policy's own networks
    assert model._planner_networks(False)[0] is model.policy.actor


def test_the_planners_copies_follow_weights_loaded_or_edited_outside_training() -> None:
    model = tiny_model(mixed_precision=True)
    other = tiny_model(seed=1)
    model._planner_networks(True)  # the copies exist
    model.policy.load_state_dict(other.policy.state_dict())  # SB3's idiom, not set_parameters
    actor = model._planner_networks(True)[0]
    np.testing.assert_allclose(actor.net[0].weight.float(), other.policy.actor.net[0].weight.detach(), atol=1e-2)
    assert not np.allclose(actor.net[0].weight.float(), tiny_model().policy.actor.net[0].weight.detach(), atol=1e-2)
    with th.no_grad():
        model.policy.actor.net[0].weight.mul_(2.0)  # an edit in place
    actor = model._planner_networks(True)[0]
    np.testing.assert_allclose(actor.net[0].weight.float(), model.policy.actor.net[0].weight.detach(), atol=2e-2)


def test_the_state_normaliser_keeps_half_bounded_and_zero_width_dimensions_in_the_space() -> None:
    from sb3_dualsmc.common.networks import StateNormalizer

    inf = np.inf
    half = StateNormalizer(spaces.Box(np.array([0.0, -inf], np.float32), np.array([inf, 1.0], np.float32)))
    # clamped on every finite side, whatever the other dimensions are
    np.testing.assert_allclose(half.clamp(th.tensor([[-3.0, 5.0], [2.0, -7.0]])), [[0.0, 1.0], [2.0, -7.0]])
    squashed = half.squash(th.tensor([[-30.0, 30.0], [0.0, 0.0], [30.0, -30.0]]))
    assert (squashed[:, 0] >= 0).all() and (squashed[:, 1] <= 1).all()
    np.testing.assert_allclose(squashed[:, 0], [0.0, np.log(2.0), 30.0], atol=1e-6)  # 0 + softplus
    np.testing.assert_allclose(squashed[:, 1], [1.0, 1.0 - np.log(2.0), -29.0], atol=1e-6)  # 1 − softplus(−x)
    fixed = StateNormalizer(spaces.Box(np.array([0.0, 0.5], np.float32), np.array([2.0, 0.5], np.float32)))
    np.testing.assert_allclose(fixed.squash(th.tensor([[5.0, 3.0], [-5.0, -3.0]]))[:, 1], [0.5, 0.5])
    np.testing.assert_allclose(fixed(th.tensor([[1.0, 0.5]])), [[0.0, 0.0]])
    # fully bounded: tanh into the box, exactly as before
    box = StateNormalizer(spaces.Box(np.zeros(2, np.float32), np.array([2.0, 1.0], np.float32)))
    out = th.tensor([[0.3, -1.2]])
    th.testing.assert_close(box.squash(out), box.denormalize(th.tanh(out)), rtol=0, atol=0)


def test_fourier_state_features_feed_every_state_reading_network_and_survive_save_load(tmp_path) -> None:
    from sb3_dualsmc.common.networks import StateNormalizer

    normalizer = StateNormalizer(spaces.Box(np.zeros(2, np.float32), np.array([2.0, 1.0], np.float32)), fourier_frequencies=3)
    assert normalizer.feature_dim == 2 + 2 * 3 * 2
    features = normalizer.features(th.tensor([[1.0, 0.75]]))  # normalised (0, 0.5)
    np.testing.assert_allclose(features[0, :2], [0.0, 0.5])
    # sin(2^k π u) for u = 0 then 0.5, k = 0, 1, 2; then the cosines
    np.testing.assert_allclose(features[0, 2:8], [0, 0, 0, 1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(features[0, 8:], [1, 1, 1, 0, -1, 1], atol=1e-6)
    # two states 0.02 apart across a wall differ by O(1) in the top octave, not by 0.02
    fine = StateNormalizer(spaces.Box(np.zeros(2, np.float32), np.array([2.0, 1.0], np.float32)), fourier_frequencies=6)
    close = fine.features(th.tensor([[1.0, 0.49], [1.0, 0.51]]))
    assert (close[0] - close[1]).abs().max() > 0.5

    kwargs = {**TINY["policy_kwargs"], "state_fourier_frequencies": 2}
    model = tiny_model(short_episodes(steps=30), learning_starts=10, policy_kwargs=kwargs)
    policy = model.policy
    width = 2 + 2 * 2 * 2
    assert policy.critic.weights[0].shape[1] == width + 2  # (features, action)
    assert policy.actor.net[0].in_features == width * (model.top_m + 1)
    assert policy.transition_model.net[0].in_features == width + 2
    model.learn(40)
    obs = np.array([0.5, 1.5, 0.2, 0.3], dtype=np.float32)
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "fourier")
    loaded = DualSMC.load(tmp_path / "fourier", buffer_size=10)
    assert loaded.policy.normalizer.fourier_frequencies == 2
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_fourier_networks_choose_which_networks_read_the_fourier_features() -> None:
    kwargs = {**TINY["policy_kwargs"], "state_fourier_frequencies": 2, "fourier_networks": ["critic", "actor"]}
    policy = tiny_model(policy_kwargs=kwargs).policy
    assert policy.critic.normalizer.feature_dim == policy.actor.normalizer.feature_dim == 2 + 8
    assert policy.observation_model.normalizer.feature_dim == policy.transition_model.normalizer.feature_dim == 2
    with pytest.raises(ValueError, match="fourier_networks"):
        tiny_model(policy_kwargs={**TINY["policy_kwargs"], "state_fourier_frequencies": 2, "fourier_networks": ["qnet"]})


def test_uniform_negatives_add_states_drawn_over_the_whole_state_space_to_z_loss(monkeypatch) -> None:
    """Z's loss gains a third term, −mean log(1 − Z(o, u)) over states u uniform on the state space's box."""
    model = tiny_model(discriminator_negatives=4, discriminator_uniform_negatives=64, learning_starts=10)
    model.learn(40)
    model.shared_proposal_pass = False  # (Z's loss alone, as its own term)
    z_model = model.policy.observation_model
    scored: list[th.Tensor] = []
    original = z_model.logits

    def capture(features, states):
        out = original(features, states)
        scored.append((states.detach().clone(), out.detach().clone()))
        return out

    monkeypatch.setattr(z_model, "logits", capture)
    data = model.replay_buffer.sample(16)
    logs: dict = {}
    th.manual_seed(0)
    with_uniform = model._filter_losses(data, logs)[0].compute()  # Z's loss
    states, logits = scored[-1]
    assert states.shape == (16, 1 + 4 + 4 + 64, 2)  # true state, K subsample, proposals, uniform states
    uniform = states[:, -64:].reshape(-1, 2)
    low, high = th.as_tensor(model.state_space.low), th.as_tensor(model.state_space.high)
    assert bool(((uniform >= low) & (uniform <= high)).all())
    # spread over the whole building (x in [0, 2], y in [0, 1]) on both floors, not around the belief
    assert uniform[:, 0].min() < 0.1 and uniform[:, 0].max() > 1.9
    assert 0.4 < float((uniform[:, 1] > 0.5).float().mean()) < 0.6
    model.discriminator_uniform_negatives = 0
    th.manual_seed(0)
    without = model._filter_losses(data, logs)[0].compute()
    extra = -th.nn.functional.logsigmoid(-logits[:, -64:]).mean(-1).mean()
    assert float((with_uniform - without).detach()) == pytest.approx(float(extra), rel=1e-4, abs=1e-6)
