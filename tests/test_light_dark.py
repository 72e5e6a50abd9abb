"""Tests of the 3-D light-dark navigation domain (DualSMC, Wang et al., IJCAI 2020, Section 5.2)."""

import math
import os
import subprocess
import sys
import warnings

import dualsmc_envs.light_dark as ld
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

ld.register()


@pytest.fixture(scope="module")
def env():
    env = ld.LightDark3DEnv(render_mode="rgb_array")
    yield env
    env.close()


def steer(env: ld.LightDark3DEnv, waypoints, max_steps: int = ld.MAX_EPISODE_STEPS):
    """Head for each waypoint in turn (within 0.25 m); return (steps, last reward, last info, states)."""
    n, reward, info, states = 0, 0.0, {}, []
    for wp in waypoints:
        while np.linalg.norm(env.position - wp) > 0.25:
            d = np.asarray(wp) - env.position
            err = math.atan2(d[1], d[0]) - math.atan2(env.heading[1], env.heading[0])
            err = (err + math.pi) % (2 * math.pi) - math.pi
            _, reward, terminated, _, info = env.step(np.array([np.clip(err / ld.MAX_TURN, -1, 1)], dtype=np.float32))
            n += 1
            states.append(info["state"])
            if terminated or n >= max_steps:
                return n, reward, info, np.array(states)
    return n, reward, info, np.array(states)


# ---------------------------------------------------------------------------------------------------------- registration
def test_registered():
    env = gym.make("LightDark3D-v0")
    try:
        assert env.spec.max_episode_steps == ld.MAX_EPISODE_STEPS == 200
        assert isinstance(env.unwrapped, ld.LightDark3DEnv)
        assert env.observation_space["image"].shape == (3, 64, 64) and env.observation_space["image"].dtype == np.uint8
        assert env.observation_space["vector"].shape == (3,)
        assert env.action_space.shape == (1,)
        space = env.unwrapped.state_space
        assert space.shape == (5,) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    finally:
        env.close()
    ld.register()  # idempotent


def test_env_checkers():
    env = gym.make("LightDark3D-v0")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(env.unwrapped)  # also checks render_mode="rgb_array" through the spec
            sb3_check_env(env.unwrapped)
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------------------- geometry
def test_layout():
    assert ld.PLATFORM_CENTERS.shape == (4, 2) and ld.TRAP_CENTERS.shape == (4, 2)
    np.testing.assert_allclose(ld.PLATFORM_CENTERS, [[-4, -3], [-2, -3], [2, -3], [4, -3]])
    np.testing.assert_allclose(ld.GOAL_CENTER, [0, 0])
    # platforms at the bottom and in the dark; the goal in the centre; traps between them, in the dark
    assert np.all(ld.PLATFORM_CENTERS[:, 1] == ld.PLATFORM_CENTERS[:, 1].min()) and np.all(~ld.is_lit(ld.PLATFORM_CENTERS))
    assert np.all(~ld.is_lit(ld.TRAP_CENTERS)) and np.all(ld.TRAP_CENTERS[:, 1] > ld.PLATFORM_CENTERS[0, 1])
    assert ld.is_lit(np.array([0.0, 3.0])) and not ld.is_lit(np.array([0.0, 0.0]))
    assert len(ld.DECAL_CENTERS) == len(set(ld.DECAL_CODES)) == 9
    assert np.all(ld.DECAL_CENTERS[:, 1] == ld.HALF_HEIGHT - 1)  # on the top wall's face
    for centre in (*ld.PLATFORM_CENTERS, ld.GOAL_CENTER, *ld.TRAP_CENTERS):
        assert not ld.overlaps_wall(centre)
    # the goal cave: walls left and right, open north and south
    for dx, dy, wall in ((-1, 0, True), (1, 0, True), (0, 1, False), (0, -1, False)):
        assert ld.overlaps_wall(ld.GOAL_CENTER + np.array([dx, dy])) == wall


def test_start_distribution(env):
    boxes = env.initial_state_space
    assert len(boxes) == 4
    seen = set()
    for seed in range(40):
        _, info = env.reset(seed=seed)
        state = info["state"]
        k = info["platform"]
        seen.add(k)
        assert boxes[k].contains(state) and env.state_space.contains(state)
        assert np.all(np.abs(state[:2] - ld.PLATFORM_CENTERS[k]) <= ld.PLATFORM_HALF_SIZE)
        np.testing.assert_array_equal(state[2:], [0, 1, 0])  # facing north, not moving
        assert not info["lit"]
    assert seen == {0, 1, 2, 3}
    for box, centre in zip(boxes, ld.PLATFORM_CENTERS, strict=True):
        np.testing.assert_allclose((box.low[:2] + box.high[:2]) / 2, centre, atol=1e-6)


def test_walls_block(env):
    # Straight into the top wall: stops touching it, then stays with speed 0.
    env.reset(seed=0, options={"state": (0.0, 2.9)})
    ys = [env.step(np.array([0.0], np.float32))[4]["state"][1] for _ in range(5)]
    np.testing.assert_allclose(ys, [3.1, 3.3, 3.3, 3.3, 3.3], atol=1e-6)
    assert env.speed == 0.0
    # Diagonally into the top wall: slides along it.
    env.reset(seed=0, options={"state": (0.0, 3.3, math.sqrt(0.5), math.sqrt(0.5))})
    _, _, _, _, info = env.step(np.array([0.0], np.float32))
    np.testing.assert_allclose(info["state"][:2], [0.2 * math.sqrt(0.5), 3.3], atol=1e-6)
    np.testing.assert_allclose(info["state"][4], 0.2 * math.sqrt(0.5), atol=1e-6)
    # Out of an alcove sideways: blocked by the alcove wall.
    env.reset(seed=0, options={"state": (-2.0, -3.0, 1.0, 0.0)})
    for _ in range(5):
        env.step(np.array([0.0], np.float32))
    np.testing.assert_allclose(env.position, [-1.5 - ld.ROBOT_HALF_SIZE, -3.0], atol=1e-6)  # alcove wall: x ∈ [-1.5, -0.5]


def test_random_walks_stay_out_of_walls():
    rng = np.random.default_rng(0)
    states = np.concatenate([ld.PLATFORM_CENTERS[rng.integers(4, size=64)], np.tile([0.0, 1.0, 0.0], (64, 1))], axis=1)
    max_y = -np.inf
    for _ in range(300):
        states = ld.LightDark3DEnv.move(states, rng.uniform(-1, 1, size=(64, 1)))
        assert not np.any(ld.overlaps_wall(states[:, :2]))
        assert np.all(states[:, 4] <= ld.SPEED + 1e-12)
        max_y = max(max_y, states[:, 1].max())
    assert max_y > -1.5  # the walks left the alcoves


def test_scalar_step_matches_vectorised_model():
    rng = np.random.default_rng(1)
    # valid random states: sampled positions that do not overlap walls
    pos = rng.uniform(ld.POSITION_LOW, ld.POSITION_HIGH, size=(4000, 2))
    pos = pos[~ld.overlaps_wall(pos)][:1000]
    theta = rng.uniform(-math.pi, math.pi, size=len(pos))
    states = np.c_[pos, np.cos(theta), np.sin(theta), np.zeros(len(pos))]
    actions = rng.uniform(-1.2, 1.2, size=(len(pos), 1))
    batch = ld.LightDark3DEnv.move(states, actions)
    single = np.array([ld._move_one(*s[:4], float(a[0])) for s, a in zip(states, actions, strict=True)])
    np.testing.assert_allclose(single, batch, atol=1e-12)
    assert np.mean(batch[:, 4] < ld.SPEED - 1e-9) > 0.05  # some moves hit walls


# ---------------------------------------------------------------------------------------------------------- rewards
def test_goal_reward(env):
    env.reset(seed=0, options={"state": (0.0, -0.65)})
    _, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert reward == 0.0 and not terminated
    _, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert reward == ld.GOAL_REWARD == 100.0 and terminated and not truncated and info["is_success"]
    # from the north too
    env.reset(seed=0, options={"state": (0.0, 0.55, 0.0, -1.0)})
    _, reward, terminated, _, info = env.step(np.array([0.0], np.float32))
    assert reward == 100.0 and terminated and info["is_success"]


@pytest.mark.parametrize("k", range(4))
def test_trap_reward(env, k):
    tx, ty = ld.TRAP_CENTERS[k]
    env.reset(seed=0, options={"state": (tx, ty + 0.75, 0.0, -1.0)})  # from the north, facing south
    _, reward, terminated, _, info = env.step(np.array([0.0], np.float32))
    assert reward == 0.0 and not terminated
    _, reward, terminated, _, info = env.step(np.array([0.0], np.float32))
    assert reward == ld.TRAP_REWARD == -100.0 and terminated and not info["is_success"] and info["in_trap"]
    r, done = ld.LightDark3DEnv.reward_and_done(info["state"][None])
    assert r[0] == -100.0 and done[0]


def test_vectorised_reward_model():
    r, done = ld.LightDark3DEnv.reward_and_done(np.array([[0.0, 0.0], [0.3, -0.35], [0.0, 0.45], [-3.0, -1.0], [-4.0, 2.0]]))
    np.testing.assert_array_equal(r, [100, 100, 0, -100, 0])
    np.testing.assert_array_equal(done, [True, True, False, True, False])


@pytest.mark.parametrize("k", range(4))
def test_informed_route_reaches_goal(k):
    """Up into the light, along the decals, down into the cave: safe from every platform, well within the limit."""
    env = ld.LightDark3DEnv(render_images=False)
    env.reset(seed=k, options={"platform": k})
    px = ld.PLATFORM_CENTERS[k][0]
    n, reward, info, states = steer(env, [(px, 2.3), (0.0, 2.3), (0.0, 0.0)])
    assert reward == 100.0 and info["is_success"] and n < 70
    assert np.any(ld.is_lit(states[:, :2]))


def test_straight_up_is_safe_but_blind_shortcuts_are_not():
    env = ld.LightDark3DEnv(render_images=False)
    outcomes = []
    for k in range(4):
        env.reset(seed=0, options={"platform": k})
        for _ in range(40):  # straight up into the light
            _, _, terminated, _, info = env.step(np.array([0.0], np.float32))
            assert not terminated
        assert info["lit"]
        # the dark shortcut that suits platform 1: up to y = -1, right by 2 m, up into the cave
        env.reset(seed=0, options={"platform": k})
        px = ld.PLATFORM_CENTERS[k][0]
        outcomes.append(steer(env, [(px, -1.0), (px + 2.0, -1.0), (px + 2.0, 0.0)])[1])
    assert outcomes[1] == 100.0 and outcomes.count(-100.0) == 2


def test_time_limit():
    env = gym.make("LightDark3D-v0", render_images=False)
    env.reset(seed=0)
    for t in range(ld.MAX_EPISODE_STEPS):
        _, _, terminated, truncated, _ = env.step(np.array([0.0], np.float32))  # up against the top wall and stay
        assert not terminated
        assert truncated == (t == ld.MAX_EPISODE_STEPS - 1)
    env.close()


# ---------------------------------------------------------------------------------------------------------- observations
def test_info_state_consistency(env):
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(3)
    prev = info["state"]
    for _ in range(60):
        obs, _, terminated, _, info = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        state = info["state"]
        assert state.dtype == np.float32 and state.shape == (5,) and env.state_space.contains(state)
        assert env.observation_space.contains(obs)
        np.testing.assert_allclose(obs["vector"], state[[4, 2, 3]], atol=1e-6)
        np.testing.assert_allclose(np.hypot(state[2], state[3]), 1.0, atol=1e-6)
        np.testing.assert_allclose(state[4], np.linalg.norm(state[:2] - prev[:2]), atol=1e-5)
        assert info["lit"] == bool(state[1] >= ld.LIGHT_Y)
        prev = state
        if terminated:
            break


def test_light_shows_far_walls_dark_does_not(env):
    state = np.array([-2.0, -1.0, 0.0, 1.0])  # facing north, 4.3 m from the top wall
    lit, dark = env.first_person(state, lit=True), env.first_person(state, lit=False)
    centre = (slice(24, 32), slice(28, 36))  # just above the horizon: the far top wall
    assert lit[centre].mean() > 80  # visible: the wall and its decal
    assert np.all(dark[centre] == 0)
    assert np.all(dark[:20, 20:44] == 0)  # sky and distant walls
    assert dark[56:].mean() > 40  # the floor just ahead is visible
    assert lit[:8].mean() > 100 and lit[:8, :, 2].mean() > lit[:8, :, 0].mean()  # blue sky


def test_depth_cutoff_distance():
    near = ld.LightDark3DEnv(dark_depth=1.0)
    far = ld.LightDark3DEnv(dark_depth=3.0)
    state = np.array([0.0, -2.0, 0.0, 1.0])  # facing north in the dark: the floor runs up to the cave's south opening
    a, b = near.first_person(state), far.first_person(state)
    assert (a.sum(axis=-1) > 0).sum() < (b.sum(axis=-1) > 0).sum()
    near.close()
    far.close()


def test_dark_images_noisy_light_images_clean(env):
    env.reset(seed=0)
    dark_state = np.array([-2.0, -2.0, 0.0, 1.0])
    lit_state = np.array([-2.0, 2.0, 0.0, 1.0])
    clean = env.first_person(dark_state).transpose(2, 0, 1).astype(np.float64)
    noisy = np.array([env.observe_image(dark_state) for _ in range(3)]).astype(np.float64)
    assert not np.array_equal(noisy[0], noisy[1])
    err = (noisy - clean)[:, (clean > 60) & (clean < 195)]  # away from the clipping at 0 and 255
    assert err.size > 3000 and abs(err.mean()) < 1.5 and 18 < err.std() < 22  # N(0, 20²)
    assert (noisy[:, clean == 0] > 0).mean() > 0.3  # the black beyond the depth cut-off is noisy too
    lit_clean = env.first_person(lit_state).transpose(2, 0, 1)
    np.testing.assert_array_equal(env.observe_image(lit_state), lit_clean)
    np.testing.assert_array_equal(env.observe_image(lit_state), env.observe_image(lit_state))
    np.testing.assert_array_equal(env.observe_image(dark_state, noise=False), clean.astype(np.uint8))


def test_decals_differ_up_close_not_far(env):
    def decal_view(k: int, distance: float) -> np.ndarray:
        x = ld.DECAL_CENTERS[k, 0]
        y = ld.DECAL_CENTERS[k, 1] - distance
        return env.first_person(np.array([x, y, 0.0, 1.0]), lit=True).astype(np.float64)

    # Two neighbouring decals seen head-on from the same distance (the rest of the view is alike): the images differ
    # much more from 0.8 m than from 3 m, where the codes are no longer resolved.
    centre = (slice(20, 44), slice(20, 44))
    close = [decal_view(k, 0.8)[centre] for k in (1, 2)]
    far = [decal_view(k, 3.0)[centre] for k in (1, 2)]
    assert np.abs(close[0] - close[1]).mean() > 3 * np.abs(far[0] - far[1]).mean()


def test_seed_determinism():
    a, b = ld.LightDark3DEnv(), ld.LightDark3DEnv()
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 1)).astype(np.float32)
    for seed in (5, 6):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        np.testing.assert_array_equal(ia["state"], ib["state"])
        for act in actions:
            for key in ("image", "vector"):
                np.testing.assert_array_equal(oa[key], ob[key])
            oa, ra, ta, _, ia = a.step(act)
            ob, rb, tb, _, ib = b.step(act)
            np.testing.assert_array_equal(ia["state"], ib["state"])
            assert ra == rb and ta == tb
            if ta:
                break
    s1 = a.reset(seed=1)[1]["state"]
    assert not np.array_equal(s1, a.reset(seed=2)[1]["state"])
    a.close()
    b.close()


def test_reset_options(env):
    _, info = env.reset(seed=0, options={"platform": 2})
    assert info["platform"] == 2
    _, info = env.reset(options={"state": (1.0, 2.0, -2.0, 0.0)})
    np.testing.assert_allclose(info["state"], [1, 2, -1, 0, 0])
    for bad in ({"state": (0.0, 3.45)}, {"state": (-1.0, 0.0)}, {"state": (0.0, 0.0, 0.0, 0.0)}, {"platform": 4}):
        with pytest.raises(ValueError):
            env.reset(options=bad)
    with pytest.raises(ValueError):
        env.step(np.array([np.nan], np.float32))


# ---------------------------------------------------------------------------------------------------------- rendering
def test_top_down_render_and_particles(env):
    env.reset(seed=0, options={"platform": 0})
    env.set_render_particles(None)
    img = env.render()
    assert img.shape == (ld.TOP_DOWN_HEIGHT, ld.TOP_DOWN_WIDTH, 3) and img.dtype == np.uint8
    # the goal (orange) at the centre, the robot (blue) at platform 0 (bottom left)
    px = ld.TOP_DOWN_PIXELS_PER_CELL
    r, c = ld.TOP_DOWN_HEIGHT // 2, ld.TOP_DOWN_WIDTH // 2
    goal = img[r - 4 : r + 4, c - 4 : c + 4].reshape(-1, 3).mean(axis=0)
    assert goal[0] > 150 and goal[2] < 80
    rr, cc = int(7.5 * px), int(1.5 * px)
    robot = img[rr - 3 : rr + 3, cc - 3 : cc + 3].reshape(-1, 3).mean(axis=0)
    assert robot[2] > 150 and robot[2] > robot[0] + 50  # blue (with the white nose)
    particles = np.array([[2.0, 2.0, 0.0, 1.0, 0.0], [3.0, 2.0, 0.0, 1.0, 0.0]])
    env.set_render_particles(particles, np.array([1.0, 0.5]))
    with_particles = env.render()
    diff = np.any(with_particles != img, axis=-1)
    rows, cols = np.nonzero(diff)
    assert diff.sum() > 20
    assert 1.5 * px < rows.mean() < 2.5 * px and 7 * px < cols.mean() < 9 * px  # around (2.5, 2): row 2.5, col 8
    env.set_render_particles(None)
    np.testing.assert_array_equal(env.render(), img)
    # rendering the top-down view does not disturb the observation's rendering
    state = np.array([-2.0, -1.0, 0.0, 1.0])
    before = env.first_person(state)
    env.render()
    np.testing.assert_array_equal(env.first_person(state), before)


def test_no_render_mode_and_no_images():
    env = ld.LightDark3DEnv(render_images=False)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (3, 64, 64) and not obs["image"].any()
    with pytest.warns(UserWarning):
        assert env.render() is None
    assert env._mjr is None  # no GL context was created
    env.close()


def test_renders_headless_when_mujoco_was_imported_first():
    """
    ``mujoco.GLContext`` is bound when ``mujoco`` is imported (GLFW with ``MUJOCO_GL`` unset, which needs a display);
    the env picks its context from ``MUJOCO_GL`` when it first renders, so importing ``mujoco`` before the env (and a
    Gymnasium MuJoCo env rendering in the same process) still renders off-screen, with no error at exit.
    """
    script = (
        "import mujoco, gymnasium as gym, numpy as np, dualsmc_envs\n"
        "r = gym.make('ModifiedReacher-v0', render_mode='rgb_array'); r.reset(seed=0); r.render()\n"
        "e = gym.make('LightDark3D-v0'); obs, _ = e.reset(seed=0)\n"
        "print(obs['image'].shape, int(obs['image'].std() > 1))\n"
    )
    environ = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    result = subprocess.run([sys.executable, "-c", script], env=environ, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["(3,", "64,", "64)", "1"]
    assert "GLFWError" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr
