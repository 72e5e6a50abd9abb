"""Tests of the floor positioning domain (DualSMC, Wang et al., IJCAI 2020, Section 5.1)."""

import dualsmc_envs
import gymnasium as gym
import numpy as np
import pytest
from dualsmc_envs import FloorPositioningEnv
from dualsmc_envs.floor_positioning import TARGET_RADIUS
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env


def make_env(state: tuple[float, float], **kwargs) -> FloorPositioningEnv:
    env = FloorPositioningEnv(obs_noise_std=0.0, **kwargs)
    env.reset(seed=0, options={"state": state})
    return env


def obs_at(state: tuple[float, float]) -> np.ndarray:
    obs, _ = FloorPositioningEnv(obs_noise_std=0.0).reset(seed=0, options={"state": state})
    return obs


def test_paper_example_observation():
    obs = obs_at((0.95, 0.3))
    assert obs.dtype == np.float32 and obs.shape == (4,)
    np.testing.assert_allclose(obs, [0.95, 1.05, 0.3, 0.2], atol=1e-6)


def test_observation_noise():
    env = FloorPositioningEnv(obs_noise_std=0.01)
    obs = np.array([env.reset(seed=i, options={"state": (0.95, 0.3)})[0] for i in range(200)])
    err = obs - np.array([0.95, 1.05, 0.3, 0.2])
    assert np.all(np.abs(err.mean(axis=0)) < 0.003)
    np.testing.assert_allclose(err.std(axis=0), 0.01, rtol=0.25)


@pytest.mark.parametrize("x", [0.0, 0.2, 0.4, 0.95, 1.2, 1.7, 2.0])
@pytest.mark.parametrize("y", [0.1, 0.2, 0.3, 0.4])
def test_ambiguous_band_identical_on_both_floors(x, y):
    np.testing.assert_allclose(obs_at((x, y)), obs_at((x, y + 0.5)), atol=1e-6)


@pytest.mark.parametrize(
    "lower, upper",
    [
        ((0.2, 0.05), (0.2, 0.55)),  # lower stub at x=0.4 blocks the right ray, upper one at 1.2 does not
        ((0.8, 0.05), (0.8, 0.55)),  # lower stub blocks the left ray, upper stub the right ray
        ((1.5, 0.05), (1.5, 0.55)),  # upper stub at 1.2 blocks the left ray
        ((0.2, 0.45), (0.2, 0.95)),
        ((1.0, 0.45), (1.0, 0.95)),
        ((1.5, 0.45), (1.5, 0.95)),
    ],
)
def test_outside_band_floors_distinguishable(lower, upper):
    assert np.max(np.abs(obs_at(lower) - obs_at(upper))) > 0.1


def test_stub_distances():
    np.testing.assert_allclose(obs_at((0.2, 0.05)), [0.2, 0.2, 0.05, 0.45], atol=1e-6)
    np.testing.assert_allclose(obs_at((0.8, 0.45)), [0.4, 1.2, 0.45, 0.05], atol=1e-6)
    np.testing.assert_allclose(obs_at((1.0, 0.55)), [1.0, 0.2, 0.05, 0.45], atol=1e-6)
    np.testing.assert_allclose(obs_at((1.5, 0.95)), [0.3, 0.5, 0.45, 0.05], atol=1e-6)


def assert_refused(state, action):
    env = make_env(state)
    before = env.state.copy()
    _, _, _, _, info = env.step(np.array(action, dtype=np.float32))
    np.testing.assert_array_equal(env.state, before)
    np.testing.assert_array_equal(info["state"], before)


@pytest.mark.parametrize(
    "state, action",
    [
        ((1.0, 0.48), (0.0, 1.0)),  # lower floor up through the middle wall
        ((1.0, 0.52), (0.0, -1.0)),  # upper floor down through the middle wall
        ((1.0, 0.45), (0.0, 1.0)),  # lower floor, landing on the middle wall
        ((1.0, 0.55), (0.0, -1.0)),  # upper floor, landing on the middle wall
        ((1.0, 0.46), (0.5, 1.0)),  # lower floor diagonally beyond the middle wall
        ((0.02, 0.3), (-1.0, 0.0)),  # out through the left wall
        ((1.98, 0.3), (1.0, 0.0)),  # out through the right wall
        ((1.0, 0.02), (0.0, -1.0)),  # out through the floor
        ((1.0, 0.98), (0.0, 1.0)),  # out through the roof
        ((0.38, 0.45), (1.0, 0.0)),  # lower top stub, left to right
        ((0.42, 0.45), (-1.0, 0.0)),  # lower top stub, right to left
        ((0.35, 0.45), (1.0, 0.0)),  # lower top stub, landing on it (touching)
        ((0.38, 0.38), (1.0, 1.0)),  # lower top stub, entering its y range while crossing
        ((0.38, 0.05), (1.0, 0.0)),  # lower bottom stub, left to right
        ((0.42, 0.05), (-1.0, 0.0)),  # lower bottom stub, right to left
        ((0.42, 0.12), (-1.0, -1.0)),  # lower bottom stub, diagonally
        ((1.18, 0.55), (1.0, 0.0)),  # upper bottom stub, left to right
        ((1.22, 0.55), (-1.0, 0.0)),  # upper bottom stub, right to left
        ((1.18, 0.95), (1.0, 0.0)),  # upper top stub, left to right
        ((1.22, 0.95), (-1.0, 0.0)),  # upper top stub, right to left
        ((1.22, 0.88), (-1.0, 1.0)),  # upper top stub, diagonally
    ],
)
def test_refused_moves(state, action):
    assert_refused(state, action)


@pytest.mark.parametrize(
    "state, action",
    [
        ((1.0, 0.3), (0.4, -0.6)),
        ((0.38, 0.3), (1.0, 0.0)),  # passes x=0.4 in the ambiguous band (no stub there)
        ((1.18, 0.75), (1.0, 1.0)),  # passes x=1.2 in the upper ambiguous band
        ((0.2, 0.45), (1.0, 0.0)),  # near a stub, not crossing it
        ((1.0, 0.3), (3.0, -7.0)),  # clipped to (1, -1)
    ],
)
def test_allowed_moves(state, action):
    env = make_env(state)
    env.step(np.array(action, dtype=np.float32))
    expected = np.array(state) + 0.05 * np.clip(action, -1, 1)
    np.testing.assert_allclose(env.state, expected, atol=1e-6)
    assert env.state.dtype == np.float32


def test_vectorised_models_match_step():
    rng = np.random.default_rng(0)
    env = FloorPositioningEnv(obs_noise_std=0.0)
    env.reset(seed=0)
    env.state_space.seed(0)
    states = np.array([env.state_space.sample() for _ in range(300)])
    states[:, 1] = np.where(np.abs(states[:, 1] - 0.5) < 1e-3, 0.3, states[:, 1])
    actions = rng.uniform(-1, 1, size=(300, 2))
    batch_next = FloorPositioningEnv.move(states, actions)
    batch_obs = FloorPositioningEnv.observe(batch_next)
    for s, a, n, o in zip(states, actions, batch_next, batch_obs, strict=True):
        env.reset(options={"state": s})
        obs, *_ = env.step(a)
        np.testing.assert_array_equal(env.state, n)
        np.testing.assert_array_equal(obs, o)


@pytest.mark.parametrize(
    "state, action, reward, terminated",
    [
        ((1.95, 0.25), (1.0, 0.0), 100.0, True),  # lower true target (2, 0.25)
        ((0.05, 0.75), (-1.0, 0.0), 100.0, True),  # upper true target (0, 0.75)
        ((0.05, 0.25), (-1.0, 0.0), -100.0, False),  # lower false target (0, 0.25)
        ((1.95, 0.75), (1.0, 0.0), -100.0, False),  # upper false target (2, 0.75)
        ((1.95, 0.75 - 0.5), (-1.0, 0.0), 0.0, False),  # moving away from the target
        ((2.0 - 0.05, 0.25 + TARGET_RADIUS + 0.01), (0.0, 0.0), 0.0, False),  # just outside the radius
    ],
)
def test_rewards_and_termination(state, action, reward, terminated):
    env = make_env(state)
    _, r, term, trunc, info = env.step(np.array(action, dtype=np.float32))
    assert r == reward
    assert term is terminated
    assert trunc is False
    assert info["is_success"] is terminated


def test_false_target_stays_penalised():
    env = make_env((2.0, 0.75))
    for _ in range(3):
        _, r, term, _, _ = env.step(np.zeros(2, dtype=np.float32))
        assert r == -100.0 and not term


def test_truncation_at_200_steps():
    env = gym.make("FloorPositioning-v0")
    assert env.spec.max_episode_steps == 200
    env.reset(seed=3)
    for t in range(1, 201):
        _, r, terminated, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
        assert r == 0.0 and not terminated
        assert truncated == (t == 200)


def test_info_state_and_floor():
    env = FloorPositioningEnv()
    _, info = env.reset(seed=1)
    assert info["state"].dtype == np.float32 and info["state"].shape == (2,)
    np.testing.assert_array_equal(info["state"], env.state)
    assert info["floor"] == int(env.state[1] > 0.5)
    assert info["is_success"] is False
    for _ in range(10):
        _, _, _, _, info = env.step(env.action_space.sample())
        np.testing.assert_array_equal(info["state"], env.state)
        assert info["state"] is not env.state
        assert info["floor"] == int(env.state[1] > 0.5)


def test_start_distribution():
    env = FloorPositioningEnv()
    starts = np.array([env.reset(seed=i)[1]["state"] for i in range(400)])
    x, y = starts[:, 0], starts[:, 1]
    assert np.all((x >= 0.8) & (x <= 1.2))
    lower = (y >= 0.1) & (y <= 0.4)
    upper = (y >= 0.6) & (y <= 0.9)
    assert np.all(lower | upper)
    assert 0.35 < lower.mean() < 0.65
    assert x.std() > 0.08  # spread over [0.8, 1.2], not a constant
    assert all(env.initial_state_space[0].contains(s) for s in starts[lower])
    assert all(env.initial_state_space[1].contains(s) for s in starts[upper])


def test_spaces_attributes():
    env = FloorPositioningEnv()
    np.testing.assert_array_equal(env.state_space.low, [0, 0])
    np.testing.assert_array_equal(env.state_space.high, [2, 1])
    assert env.state_space.dtype == np.float32
    lo, up = env.initial_state_space
    np.testing.assert_allclose(lo.low, [0.8, 0.1], atol=1e-7)
    np.testing.assert_allclose(lo.high, [1.2, 0.4], atol=1e-7)
    np.testing.assert_allclose(up.low, [0.8, 0.6], atol=1e-7)
    np.testing.assert_allclose(up.high, [1.2, 0.9], atol=1e-7)
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32


def rollout(seed: int) -> tuple[np.ndarray, np.ndarray]:
    env = FloorPositioningEnv()
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    observations, states = [obs], [info["state"]]
    for _ in range(30):
        obs, _, _, _, info = env.step(env.action_space.sample())
        observations.append(obs)
        states.append(info["state"])
    return np.array(observations), np.array(states)


def test_seeding():
    obs_a, states_a = rollout(7)
    obs_b, states_b = rollout(7)
    obs_c, states_c = rollout(8)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(states_a, states_b)
    assert not np.allclose(obs_a, obs_c)
    assert not np.allclose(states_a, states_c)


def test_reset_options_validation():
    env = FloorPositioningEnv()
    for bad in [(2.5, 0.3), (-0.1, 0.3), (1.0, 1.2), (1.0, 0.5), (1.0,)]:
        with pytest.raises(ValueError):
            env.reset(options={"state": bad})


def test_checkers():
    gym_check_env(gym.make("FloorPositioning-v0", render_mode="rgb_array").unwrapped)
    env = gym.make("FloorPositioning-v0")
    gym_check_env(env.unwrapped)
    sb3_check_env(env)


def test_register_idempotent():
    import importlib

    importlib.reload(dualsmc_envs)
    assert "FloorPositioning-v0" in gym.registry
    spec = gym.spec("FloorPositioning-v0")
    assert spec.entry_point == "dualsmc_envs.floor_positioning:FloorPositioningEnv"


def test_render():
    env = make_env((0.95, 0.3), render_mode="rgb_array")
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape == (200, 400, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 5  # walls, bands, targets, robot, background
    # Robot moves -> image changes.
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    moved = env.render()
    assert not np.array_equal(img, moved)
    # Particles change the image, weights change it again, None removes them.
    particles = np.array([[0.5, 0.2], [1.5, 0.8], [1.0, 0.7]])
    env.set_render_particles(particles)
    with_particles = env.render()
    assert not np.array_equal(with_particles, moved)
    env.set_render_particles(particles, np.array([1.0, 0.0, 0.5]))
    assert not np.array_equal(env.render(), with_particles)
    env.set_render_particles(None)
    np.testing.assert_array_equal(env.render(), moved)
    with pytest.raises(ValueError):
        env.set_render_particles(np.zeros((3, 3)))
