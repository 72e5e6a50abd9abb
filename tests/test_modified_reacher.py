"""Tests of the modified Reacher domain (DualSMC, Wang et al., IJCAI 2020, Section 5.3), built on MuJoCo Reacher-v5."""

import warnings

import dualsmc_envs
import gymnasium as gym
import numpy as np
import pytest
from dualsmc_envs import FullyObserved, ModifiedReacherEnv
from dualsmc_envs.modified_reacher import MAX_DISTANCE, STATE_DIM, TARGET_RADIUS
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from tiny import TINY

ENV_ID = "ModifiedReacher-v0"
TINY = {
    **{k: v for k, v in TINY.items() if k not in ("planner_resample_every", "resample_every")},
    "planning_horizon": 1,
    "buffer_size": 1000,
    "learning_starts": 50,
}


def random_actions(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, 2)).astype(np.float32)


def fingertip(qpos: tuple[float, float]) -> np.ndarray:
    state = np.zeros(STATE_DIM)
    state[:4] = np.cos(qpos[0]), np.cos(qpos[1]), np.sin(qpos[0]), np.sin(qpos[1])
    return ModifiedReacherEnv.fingertip_position(state)


# --- registration and spaces ---------------------------------------------------------------------------------------
def test_registered_with_reacher_v5s_time_limit_and_action_space():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 50 == gym.spec("Reacher-v5").max_episode_steps
    assert env.spec.entry_point == "dualsmc_envs.modified_reacher:ModifiedReacherEnv"
    assert env.action_space == gym.make("Reacher-v5").action_space
    assert env.observation_space.shape == (7,) and env.observation_space.dtype == np.float32
    base = env.unwrapped
    for space in (base.observation_space, base.state_space, base.initial_state_space):
        assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert base.state_space.shape == (STATE_DIM,) and base.state_space.dtype == np.float32
    assert np.all(base.initial_state_space.low >= base.state_space.low)
    assert np.all(base.initial_state_space.high <= base.state_space.high)
    np.testing.assert_allclose(base.state_space.high[6:], [TARGET_RADIUS, TARGET_RADIUS])


def test_register_idempotent():
    import importlib

    importlib.reload(dualsmc_envs)
    assert gym.spec(ENV_ID).entry_point == "dualsmc_envs.modified_reacher:ModifiedReacherEnv"


def test_checkers_pass_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(ENV_ID, render_mode="rgb_array", width=64, height=64).unwrapped)
        env = gym.make(ENV_ID)
        gym_check_env(env.unwrapped)
        sb3_check_env(env)


# --- the observation hides the target ----------------------------------------------------------------------------------
def test_observation_is_the_joints_and_a_distance():
    env = gym.make(ENV_ID, obs_noise_std=0.0)
    obs, info = env.reset(seed=0)
    for action in random_actions(50):
        state = info["state"]
        # the joint part is the state's, the last component the fingertip-target distance: no target coordinate
        np.testing.assert_array_equal(obs[:6], state[:6])
        assert obs[6] == pytest.approx(info["distance"], abs=1e-6)
        obs, _, _, _, info = env.step(action)


@pytest.mark.parametrize("qpos", [(0.0, 1.2), (1.0, -2.0), (-2.5, 1.5)])
def test_same_joints_and_distance_different_targets_give_the_same_observations(qpos):
    # two targets 0.05 from the fingertip, mirrored across the line from the base to the fingertip (inside the disc)
    tip = fingertip(qpos)
    side = 0.05 * np.array([-tip[1], tip[0]]) / np.linalg.norm(tip)
    targets = [tip + side, tip - side]
    assert max(np.linalg.norm(t) for t in targets) < TARGET_RADIUS
    runs = []
    for target in targets:
        env = gym.make(ENV_ID)
        obs, info = env.reset(seed=3, options={"target": target, "qpos": qpos, "qvel": (0.0, 0.0)})
        np.testing.assert_allclose(info["state"][6:], target, atol=1e-7)
        observations = [obs]
        for _ in range(10):  # no torque and no gravity in the plane: the arm stays, and the distance with it
            observations.append(env.step(np.zeros(2, dtype=np.float32))[0])
        runs.append(np.array(observations))
    # the same noise-free observations, and the same noise stream (same seed): the same observations, although the
    # targets lie 0.1 apart; any function of the observations takes the same value for both
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)
    assert np.std(runs[0][:, 6]) > 0.003  # the noise is there
    # a target at another distance is told apart
    third = gym.make(ENV_ID).reset(seed=3, options={"target": 0.3 * tip, "qpos": qpos, "qvel": (0.0, 0.0)})[0]
    assert abs(third[6] - runs[0][0, 6]) > 0.02


def test_distance_noise_has_the_stated_std():
    env = ModifiedReacherEnv()  # default obs_noise_std = 0.01
    assert env.obs_noise_std == 0.01
    options = {"target": (0.1, 0.1), "qpos": (0.5, -0.5), "qvel": (0.0, 0.0)}
    errors = []
    for seed in range(600):
        obs, info = env.reset(seed=seed, options=options)
        errors.append(obs[6] - info["distance"])
    errors = np.array(errors)
    assert abs(errors.mean()) < 0.002  # 5 standard errors
    assert errors.std() == pytest.approx(0.01, rel=0.15)
    # a noise-free version observes the distance itself
    obs, info = ModifiedReacherEnv(obs_noise_std=0.0).reset(seed=0, options=options)
    assert obs[6] == pytest.approx(info["distance"], abs=1e-7)


def test_noise_along_an_episode_is_independent_of_the_state():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=1)
    errors = [obs[6] - info["distance"]]
    for action in random_actions(49, seed=1):
        obs, _, _, _, info = env.step(action)
        errors.append(obs[6] - info["distance"])
    assert 0.005 < np.std(errors) < 0.016 and abs(np.mean(errors)) < 0.006


# --- the true state ------------------------------------------------------------------------------------------------------
def test_info_state_matches_mujoco():
    env = gym.make(ENV_ID)
    base = env.unwrapped
    _, info = env.reset(seed=2)
    assert base.initial_state_space.contains(info["state"])
    for action in random_actions(50, seed=2):
        state = info["state"]
        assert state.dtype == np.float32 and state.shape == (STATE_DIM,)
        assert base.state_space.contains(state)
        q, qvel = base.data.qpos[:2], base.data.qvel[:2]
        np.testing.assert_allclose(state[:4], [np.cos(q[0]), np.cos(q[1]), np.sin(q[0]), np.sin(q[1])], atol=1e-6)
        np.testing.assert_allclose(state[4:6], qvel, rtol=1e-6, atol=1e-6)  # far from the +-50 rad/s clip here
        np.testing.assert_allclose(state[6:], base.data.body("target").xpos[:2], atol=1e-7)
        if abs(q[1]) < 2.9:  # at joint 1's limit MuJoCo's body positions lag the joints by a physics substep
            tip = base.data.body("fingertip").xpos[:2]
            np.testing.assert_allclose(ModifiedReacherEnv.fingertip_position(state), tip, atol=1e-5)
        info["state"][:] = 0  # a copy: writing to it changes nothing
        assert base._state()[0] != 0
        _, _, _, _, info = env.step(action)


def test_the_declared_observed_state_components_are_observed_without_noise():
    """``observed_state_dims`` tells a filter which state components the observation holds exactly."""
    env = gym.make(ENV_ID)
    pairs = env.unwrapped.observed_state_dims
    assert [i for i, _ in pairs] == list(range(6))  # the joints' cos/sin and velocities; not the target
    obs, info = env.reset(seed=3)
    for action in random_actions(50, seed=3):
        for i, j in pairs:
            assert obs[j] == info["state"][i]
        obs, _, _, _, info = env.step(action)


def test_start_distribution_is_reacher_v5s():
    env = ModifiedReacherEnv()
    states = np.array([env.reset(seed=seed)[1]["state"] for seed in range(300)])
    box = env.initial_state_space
    assert np.all((states[:, :6] >= box.low[:6]) & (states[:, :6] <= box.high[:6]))
    radius = np.linalg.norm(states[:, 6:], axis=1)
    assert radius.max() < TARGET_RADIUS and np.quantile(radius, 0.5) > 0.12  # uniform in the disc: median 0.2/sqrt(2)


def test_velocities_are_clipped_to_the_state_bounds():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    for _ in range(50):  # full torque on joint 0 spins it past 50 rad/s
        obs, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert env.unwrapped.data.qvel[0] > 60.0
    assert info["state"][4] == np.float32(50.0) == obs[4]
    assert env.unwrapped.state_space.contains(info["state"]) and env.observation_space.contains(obs)


def test_observe_is_the_noise_free_observation_model():
    env = gym.make(ENV_ID, obs_noise_std=0.0)
    obs, info = env.reset(seed=4)
    predicted, observed = [], []
    for action in random_actions(50, seed=4):
        predicted.append(ModifiedReacherEnv.observe(info["state"]))
        observed.append(obs)
        obs, _, _, _, info = env.step(0.3 * action)
    np.testing.assert_allclose(np.array(predicted), np.array(observed), atol=1e-5)
    distances = np.array(observed)[:, 6]
    assert distances.min() >= 0.0 and distances.max() <= MAX_DISTANCE


# --- Reacher-v5's reward and episodes ---------------------------------------------------------------------------------
def test_rewards_states_and_truncation_are_reacher_v5s():
    ours, reacher = gym.make(ENV_ID), gym.make("Reacher-v5")
    actions = random_actions(100, seed=5)
    for episode, seed in enumerate((11, None)):  # the second episode continues both random streams
        _, info = ours.reset(seed=seed)
        reacher_obs, _ = reacher.reset(seed=seed)
        np.testing.assert_allclose(info["state"][6:], reacher_obs[4:6], atol=1e-7)
        for t in range(50):
            action = actions[50 * episode + t]
            _, reward, terminated, truncated, info = ours.step(action)
            reacher_obs, reacher_reward, reacher_terminated, reacher_truncated, reacher_info = reacher.step(action)
            assert reward == reacher_reward
            assert info["reward_dist"] == reacher_info["reward_dist"] and info["reward_ctrl"] == reacher_info["reward_ctrl"]
            assert info["distance"] == pytest.approx(-reacher_info["reward_dist"], abs=1e-12)
            assert (terminated, truncated) == (reacher_terminated, reacher_truncated) == (False, t == 49)
            np.testing.assert_allclose(info["state"][[0, 1, 2, 3]], reacher_obs[:4], atol=1e-6)
            np.testing.assert_allclose(info["state"][4:6], reacher_obs[6:8], rtol=1e-6, atol=1e-6)


def test_success_is_the_fingertip_touching_the_target():
    env = ModifiedReacherEnv()
    qpos = (0.4, -1.5)
    _, info = env.reset(seed=0, options={"target": fingertip(qpos) + np.array([0.015, 0.0]), "qpos": qpos, "qvel": (0.0, 0.0)})
    assert info["is_success"] and info["distance"] == pytest.approx(0.015, abs=1e-6)
    _, info = env.reset(seed=0, options={"target": fingertip(qpos) + np.array([0.03, 0.0]), "qpos": qpos, "qvel": (0.0, 0.0)})
    assert not info["is_success"]
    assert env.step(np.zeros(2, dtype=np.float32))[4]["is_success"] is False


def test_seeds_reproduce_episodes():
    def episode(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        env = gym.make(ENV_ID)
        obs, info = env.reset(seed=seed)
        observations, rewards, states = [obs], [], [info["state"]]
        for action in random_actions(50, seed=6):
            obs, reward, _, _, info = env.step(action)
            observations.append(obs), rewards.append(reward), states.append(info["state"])
        return np.array(observations), np.array(rewards), np.array(states)

    first, again, other = episode(8), episode(8), episode(9)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(first[0], other[0]) and not np.allclose(first[2][0, 6:], other[2][0, 6:])


def test_reset_options_are_validated():
    env = ModifiedReacherEnv()
    for bad in [{"target": (0.2, 0.1)}, {"target": (0.1,)}, {"qpos": (0.0, 3.1)}, {"qvel": (np.nan, 0.0)}]:
        with pytest.raises(ValueError):
            env.reset(seed=0, options=bad)
    with pytest.raises(ValueError):
        ModifiedReacherEnv(obs_noise_std=-0.1)
    with pytest.raises(ValueError):
        ModifiedReacherEnv(render_mode="human")


def test_fully_observed_gives_the_state():
    env = FullyObserved(gym.make(ENV_ID))
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (STATE_DIM,)
    np.testing.assert_array_equal(obs, info["state"])
    obs, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(obs, info["state"])


# --- rendering -----------------------------------------------------------------------------------------------------------
def test_rgb_array_rendering_with_particles():
    env = gym.make(ENV_ID, render_mode="rgb_array", width=96, height=96)
    env.reset(seed=0)
    plain = env.render()
    assert plain.shape == (96, 96, 3) and plain.dtype == np.uint8 and plain.std() > 5
    rng = np.random.default_rng(0)
    particles = np.zeros((50, STATE_DIM), dtype=np.float32)
    particles[:, 6:] = rng.uniform(-0.15, 0.15, size=(50, 2))
    base = env.unwrapped
    base.set_render_particles(particles, rng.random(50))
    with_particles = env.render()
    assert np.any(with_particles != plain)
    # the particles are drawn at their target positions only: moving their joint part changes nothing
    particles[:, :6] = 0.5
    base.set_render_particles(particles, None)
    unweighted = env.render()
    base.set_render_particles(particles[:, 6:], None)  # target positions alone
    np.testing.assert_array_equal(env.render(), unweighted)
    base.set_render_particles(None)
    np.testing.assert_array_equal(env.render(), plain)
    with pytest.raises(ValueError):
        base.set_render_particles(np.zeros((5, 3)))
    with pytest.raises(ValueError):
        base.set_render_particles(particles, np.ones(3))
    env.close()


def test_render_without_a_mode_returns_none():
    env = ModifiedReacherEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.render() is None


# --- DualSMC on it -------------------------------------------------------------------------------------------------------
def test_dualsmc_learns_and_saves_and_loads(tmp_path):
    from sb3_dualsmc import DualSMC

    model = DualSMC("MlpPolicy", ENV_ID, seed=0, **TINY)
    assert model.state_space.shape == (STATE_DIM,)
    assert model.static_state_dims == (6, 7)  # the target, read from the env
    model.learn(300)
    assert model._n_updates > 200
    for name in ("transition_loss", "observation_loss", "critic_loss", "actor_loss", "proposer_loss"):
        assert np.isfinite(model.logger.name_to_value[f"train/{name}"]), name
    # the replay buffer holds the true 8-D states, inside the state space
    states = model.replay_buffer.states[: model.replay_buffer.pos].reshape(-1, STATE_DIM)
    space = model.state_space
    assert np.all((states >= space.low) & (states <= space.high))

    obs = gym.make(ENV_ID).reset(seed=5)[0]
    before, state = model.predict(obs, deterministic=True)
    assert before.shape == (2,) and state[0].shape == (1, 16, STATE_DIM)
    model.save(tmp_path / "model.zip")
    loaded = DualSMC.load(tmp_path / "model.zip")
    assert loaded.policy.transition_model.static_dims == (6, 7)  # saved with the model, also loaded without an env
    after, state_after = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(before, after, atol=1e-6)
    np.testing.assert_allclose(state[0], state_after[0], atol=1e-6)
    # a second step from the carried belief agrees too
    obs2 = gym.make(ENV_ID).reset(seed=6)[0]
    np.testing.assert_allclose(
        model.predict(obs2, state=state, episode_start=np.array([False]), deterministic=True)[0],
        loaded.predict(obs2, state=state_after, episode_start=np.array([False]), deterministic=True)[0],
        atol=1e-6,
    )


def test_the_filter_and_the_discriminator_take_the_observed_joints_as_observed():
    """DualSMC reads the env's observed components: every particle, and every negative of Z, holds the observed joints."""
    import torch as th

    from sb3_dualsmc import DualSMC

    model = DualSMC("MlpPolicy", ENV_ID, seed=0, discriminator_uniform_negatives=4, **TINY)
    assert model.particle_filter.observed_dims == tuple((i, i) for i in range(6))
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=4)
    state, model.record_plans = None, True
    for t in range(5):
        action, state = model.predict(obs, state=state, episode_start=np.array([t == 0]))
        # the weighted belief at t (the state handed back is already predicted to t + 1 by T)
        particles = model.last_summary.particles.numpy()
        np.testing.assert_array_equal(particles[0, :, :6], np.broadcast_to(obs[:6], (16, 6)))
        assert np.unique(particles[0, :, 6]).size > 1  # the target is not observed: the particles still differ there
        obs, *_ = env.step(action)

    model.learn(100)
    data = model.replay_buffer.sample(8)
    np.testing.assert_array_equal(data.particles[..., :6], data.observations[:, None, :6].expand(-1, 16, -1))
    for shared_pass in (True, False):
        model.shared_proposal_pass = shared_pass
        scored = scored_by_z(model, data)
        # Z's loss: the true state, the filter's particles, the proposals and the uniform negatives (K = 16 negatives of
        # each kind, 4 uniform); P's: the proposals, in the same pass (shared_proposal_pass) or in a second one
        assert len(scored) == (1 if shared_pass else 2) and scored[0].shape[1] == 1 + 16 + 16 + 4
        for states in scored:
            th.testing.assert_close(states[..., :6], data.observations[:, None, :6].expand_as(states[..., :6]))
        assert not th.allclose(scored[0][:, 1:, 6:], data.states[:, None, 6:].expand(-1, scored[0].shape[1] - 1, -1))


def scored_by_z(model, data) -> list:
    """The states Z scores in each of its passes (``logits`` or ``logits_two_stream``) while the filter's losses run."""
    scored = []
    z_model = model.policy.observation_model
    logits, two_stream = z_model.logits, z_model.logits_two_stream
    z_model.logits = lambda features, states: scored.append(states.detach()) or logits(features, states)
    z_model.logits_two_stream = lambda features, states, *stream: (
        scored.append(states.detach()) or two_stream(features, states, *stream)
    )
    try:
        for term in model._filter_losses(data, {}):
            term.compute()
    finally:
        del z_model.logits, z_model.logits_two_stream
    return scored


def test_observed_state_dims_can_be_switched_off_and_are_validated():
    from sb3_dualsmc import DualSMC

    assert DualSMC("MlpPolicy", ENV_ID, seed=0, observed_state_dims=(), **TINY).particle_filter.observed_dims == ()
    for bad in [((8, 0),), ((0, 7),), ((0, 0), (0, 1)), ((0,),), (0, 1)]:
        with pytest.raises(ValueError, match="observed_state_dims"):
            DualSMC("MlpPolicy", ENV_ID, seed=0, observed_state_dims=bad, **TINY)


def test_the_transition_model_keeps_the_static_target_exactly():
    """The env declares the target static: T's samples keep it exactly and its likelihood ignores it."""
    import torch as th

    from sb3_dualsmc import DualSMC

    model = DualSMC("MlpPolicy", ENV_ID, seed=0, **TINY)
    t_model = model.policy.transition_model
    model.state_space.seed(0)
    states = th.as_tensor(np.stack([model.state_space.sample() for _ in range(64)]))
    actions = th.rand(64, 2) * 2 - 1
    with th.no_grad():
        next_states, _ = t_model.sample(states, actions)
        assert th.equal(next_states[:, 6:8], states[:, 6:8])
        assert not th.equal(next_states[:, :6], states[:, :6])
        moved = next_states.clone()
        moved[:, 6:8] += 0.05
        th.testing.assert_close(t_model.log_prob(states, actions, moved)[0], t_model.log_prob(states, actions, next_states)[0])
