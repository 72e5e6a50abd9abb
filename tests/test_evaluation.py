"""The held-out evaluation protocol: seeds, success, steps, false targets and the filter RMSE."""

from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

from sb3_dualsmc import DualSMC
from sb3_dualsmc.common.evaluation import HELD_OUT_SEED_OFFSET, VALIDATION_SEED_OFFSET, evaluate_pomdp

ENV_ID = "FloorPositioning-v0"


def tiny_dualsmc(n_trajectories: int = 2, planning_horizon: int = 1) -> DualSMC:
    """A DualSMC model small enough to evaluate in a second: K = 8, M = 2, one 8-unit hidden layer, seed 0."""
    return DualSMC(
        "MlpPolicy", ENV_ID, n_particles=8, top_m=2, n_trajectories=n_trajectories, planning_horizon=planning_horizon,
        buffer_size=100, seed=0, policy_kwargs={"net_arch": [8], "lstm_hidden_size": 4, "lstm_layers": 1},
    )  # fmt: skip


class ScriptedAgent:
    """
    Moves to the middle height of its floor (d_down = 0.25, the same on both floors) and walks right: a known outcome,
    the true target (2, 0.25) on the lower floor and the false target (2, 0.75) on the upper one.
    """

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        a_y = np.clip((0.25 - obs[:, 2]) / 0.05, -1, 1)
        return np.stack([np.ones_like(a_y), a_y], axis=1).astype(np.float32), state


def lower_floor_start(seed: int) -> bool:
    env = gym.make(ENV_ID)
    return bool(env.reset(seed=seed)[1]["state"][1] < 0.5)


def test_an_agent_that_always_walks_right_succeeds_exactly_on_the_lower_floor() -> None:
    n = 12
    result = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=n, batch_size=5)
    expected = [lower_floor_start(HELD_OUT_SEED_OFFSET + i) for i in range(n)]
    assert result.episode_successes == expected
    assert 0 < sum(expected) < n  # both floors occur, so the test means something
    assert result.success_rate == pytest.approx(np.mean(expected))
    # walking right from x in [0.8, 1.2] reaches x >= 2 - 0.0707 in 15-23 steps; the upper floor times out at 200
    lengths = np.asarray(result.episode_lengths)
    assert np.all((lengths[expected] >= 14) & (lengths[expected] <= 25))
    assert np.all(lengths[~np.asarray(expected)] == 200)
    assert result.mean_steps == pytest.approx(lengths[expected].mean())
    # on the upper floor, walking right ends in the false target (2, 0.75): -100 each step spent there
    assert result.false_target_rate == pytest.approx(1 - np.mean(expected))
    assert result.rmse_per_step is None and result.mean_rmse is None


def test_the_held_out_episodes_are_fixed_and_disjoint_from_training_seeds() -> None:
    first = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=6, batch_size=6)
    again = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=6, batch_size=4)
    assert first.episode_lengths == again.episode_lengths  # the batch size does not change which episodes run
    other = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=6, seed_offset=0)
    assert other.episode_lengths != first.episode_lengths
    # validation episodes (for choosing a checkpoint) are a third, disjoint set
    assert VALIDATION_SEED_OFFSET - HELD_OUT_SEED_OFFSET >= 1_000_000
    validation = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=6, seed_offset=VALIDATION_SEED_OFFSET)
    assert validation.episode_lengths != first.episode_lengths


class TouchAndLeave(gym.Env):
    """
    Five steps; ``is_success`` is True at step 2 (a fingertip that touches the target), and at step 5 too unless
    ``finish_away`` (it moved on).
    """

    observation_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, finish_away: bool) -> None:
        self.finish_away = finish_away

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        success = self.t == 2 or (self.t == 5 and not self.finish_away)
        return np.zeros(1, np.float32), 0.0, False, self.t == 5, {"is_success": success}


@pytest.mark.parametrize(("kwargs", "name"), [({"n_episodes": 0}, "n_episodes"), ({"batch_size": -1}, "batch_size")])
def test_no_episodes_or_no_batch_is_refused(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=f"{name} must be an integer >= 1"):
        evaluate_pomdp(ScriptedAgent(), ENV_ID, **{"n_episodes": 2, **kwargs})


class StillAgent:
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.zeros((len(obs), 1), np.float32), state


@pytest.mark.parametrize("finish_away", [True, False])
def test_success_is_read_from_the_last_step_of_an_episode(finish_away: bool) -> None:
    result = evaluate_pomdp(StillAgent(), lambda: TouchAndLeave(finish_away), n_episodes=3, batch_size=2)
    assert result.episode_lengths == [5, 5, 5]
    assert result.success_rate == (0.0 if finish_away else 1.0)


class StepCountingAgent(ScriptedAgent):
    """The scripted agent with a recurrent state: the steps each row has acted since its episode started."""

    def __init__(self) -> None:
        self.calls, self.starts, self.handed_over = 0, 0, []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        self.calls += 1
        counter = np.zeros(len(obs), dtype=int) if state is None else state.copy()
        if state is not None:
            self.handed_over += counter[episode_start].tolist()  # the steps of the episode that left the slot
        counter[episode_start] = 0
        self.starts += int(np.sum(episode_start))
        action, _ = super().predict(obs)
        return action, counter + 1


def test_a_finished_episode_hands_its_slot_to_the_next_one_with_a_fresh_state() -> None:
    agent = StepCountingAgent()
    n, batch = 12, 5
    result = evaluate_pomdp(agent, ENV_ID, n_episodes=n, batch_size=batch)
    assert result.episode_successes == [lower_floor_start(HELD_OUT_SEED_OFFSET + i) for i in range(n)]
    assert agent.starts == n  # each episode started exactly once, with episode_start = True
    lengths = np.asarray(result.episode_lengths)
    # a slot is handed over right after its episode's last step: its state then counts exactly that episode's steps
    assert len(agent.handed_over) == n - batch
    assert not Counter(agent.handed_over) - Counter(lengths.tolist())  # each is the length of an episode run
    # slots are refilled, so the batch is not held until its longest episode ends: far fewer calls than
    # ceil(n / batch) * 200 (= 600), at most the work spread over the slots plus the longest episode
    assert agent.calls <= lengths.sum() / batch + lengths.max()
    assert agent.calls < 3 * 200


class DictObservation(gym.ObservationWrapper):
    """FloorPositioning-v0 seen through a ``Dict`` space (as LightDark3D-v0's image and vector), the vector split in two."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        low, high = env.observation_space.low, env.observation_space.high
        self.observation_space = gym.spaces.Dict(
            {"x": gym.spaces.Box(low[:2], high[:2]), "d": gym.spaces.Box(low[2:], high[2:])}
        )

    def observation(self, obs):
        return {"x": obs[:2], "d": obs[2:]}


class DictScriptedAgent(ScriptedAgent):
    """The scripted agent for ``DictObservation``: checks that each step's batch is a dict of (n, ...) arrays."""

    def __init__(self) -> None:
        self.batches: list[dict] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        assert isinstance(obs, dict) and set(obs) == {"x", "d"}
        assert obs["x"].shape == (len(episode_start), 2) and obs["x"].dtype == np.float32
        self.batches.append({k: v.copy() for k, v in obs.items()})
        return super().predict(np.concatenate([obs["x"], obs["d"]], axis=1))


def test_dict_observations_are_batched_per_key_and_give_the_same_episodes() -> None:
    flat = evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=8, batch_size=3)
    agent = DictScriptedAgent()
    result = evaluate_pomdp(agent, lambda: DictObservation(gym.make(ENV_ID)), n_episodes=8, batch_size=3)
    # the same episodes, step for step: each slot's new observation (and each new episode's first) reached the agent
    assert result.episode_lengths == flat.episode_lengths
    assert result.episode_successes == flat.episode_successes
    first = gym.make(ENV_ID).reset(seed=HELD_OUT_SEED_OFFSET)[0]
    np.testing.assert_array_equal(agent.batches[0]["x"][0], first[:2])
    assert not np.array_equal(agent.batches[1]["x"], agent.batches[0]["x"])  # the batch follows the episodes


def test_a_dualsmc_model_is_evaluated_through_predict_with_its_belief_rmse() -> None:
    model = tiny_dualsmc()
    env_fn = lambda: gym.make(ENV_ID, max_episode_steps=10)  # noqa: E731
    result = evaluate_pomdp(model, env_fn, n_episodes=3, deterministic=True)
    assert result.n_episodes == 3 and result.deterministic
    assert result.episode_lengths == [10, 10, 10]
    assert result.rmse_per_step is not None and len(result.rmse_per_step) == 10
    # an untrained filter's belief is about as far from the truth as the building is wide, never more
    assert all(0.0 <= r <= np.hypot(2, 1) for r in result.rmse_per_step)
    assert result.mean_rmse == pytest.approx(np.mean(result.rmse_per_step))


def test_a_seeded_stochastic_evaluation_repeats_and_leaves_the_callers_rng_alone() -> None:
    import torch as th

    model = tiny_dualsmc()
    env_fn = lambda: gym.make(ENV_ID, max_episode_steps=8)  # noqa: E731
    th.manual_seed(123)
    before = th.get_rng_state()
    runs = [evaluate_pomdp(model, env_fn, n_episodes=3, batch_size=2, agent_seed=seed) for seed in (7, 7, 8)]
    assert th.equal(th.get_rng_state(), before)
    assert runs[0].rmse_per_step == runs[1].rmse_per_step
    assert runs[0].rmse_per_step != runs[2].rmse_per_step
    unseeded = [evaluate_pomdp(model, env_fn, n_episodes=3, batch_size=2) for _ in range(2)]
    assert unseeded[0].rmse_per_step != unseeded[1].rmse_per_step  # the RNG as it stands: two different draws


def test_a_seeded_stochastic_dualsmc_evaluation_gives_each_episode_its_own_draws() -> None:
    # each episode draws from a generator seeded by (agent_seed, its index): the episodes come out the same at any
    # batch size (the global RNG's draws would interleave with the episodes beside it)
    model = tiny_dualsmc(n_trajectories=3, planning_horizon=2)
    env_fn = lambda: gym.make(ENV_ID, max_episode_steps=12)  # noqa: E731
    runs = {b: evaluate_pomdp(model, env_fn, n_episodes=5, batch_size=b, agent_seed=3) for b in (1, 2, 5)}
    assert all(run.episode_generators for run in runs.values())
    assert not evaluate_pomdp(model, env_fn, n_episodes=2, deterministic=True, agent_seed=3).episode_generators
    assert not evaluate_pomdp(ScriptedAgent(), ENV_ID, n_episodes=2, agent_seed=3).episode_generators
    for batch in (2, 5):
        assert runs[batch].episode_lengths == runs[1].episode_lengths
        assert runs[batch].mean_return == pytest.approx(runs[1].mean_return, rel=1e-5)
        assert runs[batch].rmse_per_step == pytest.approx(runs[1].rmse_per_step, rel=1e-4)
    other = evaluate_pomdp(model, env_fn, n_episodes=5, batch_size=2, agent_seed=4)
    assert other.rmse_per_step != pytest.approx(runs[2].rmse_per_step, rel=1e-4)


def test_episode_generators_are_a_function_of_the_seed_and_the_episode() -> None:
    import torch as th

    from sb3_dualsmc.common.evaluation import accepts_generator, episode_generator

    draws = {(seed, e): th.rand(4, generator=episode_generator(seed, e)) for seed in (0, 1) for e in (0, 1)}
    assert th.equal(th.rand(4, generator=episode_generator(0, 1)), draws[(0, 1)])
    assert len({tuple(d.tolist()) for d in draws.values()}) == 4
    assert accepts_generator(DualSMC("MlpPolicy", ENV_ID, buffer_size=10, n_particles=4, n_trajectories=2, top_m=2))
    assert not accepts_generator(ScriptedAgent()) and not accepts_generator(object())


def test_the_rmse_compares_the_belief_after_o_t_with_s_t() -> None:
    """With full observation the belief after o_t is s_t itself: the RMSE is exactly 0 at every step (a one-step
    prediction of the belief would carry the transition model's error)."""
    from dualsmc_envs import FullyObserved

    model = DualSMC(
        "MlpPolicy",
        FullyObserved(gym.make(ENV_ID)),
        full_observation=True,
        n_particles=4,
        top_m=2,
        n_trajectories=2,
        planning_horizon=2,
        buffer_size=100,
        seed=0,
        policy_kwargs={"net_arch": [8], "lstm_hidden_size": 4, "lstm_layers": 1},
    )
    env_fn = lambda: FullyObserved(gym.make(ENV_ID, max_episode_steps=6))  # noqa: E731
    result = evaluate_pomdp(model, env_fn, n_episodes=2)
    assert result.rmse_per_step == pytest.approx([0.0] * 6, abs=1e-6)


def test_a_recorded_episode_holds_the_belief_and_the_plans_and_plots(tmp_path) -> None:
    from sb3_dualsmc.common.plotting import plot_floor_episode, record_episode

    model = tiny_dualsmc(n_trajectories=3, planning_horizon=2)
    record = record_episode(model, ENV_ID, seed=HELD_OUT_SEED_OFFSET)
    n = record["length"]
    assert len(record["states"]) == n + 1 and len(record["particles"]) == n
    assert record["particles"][0].shape == (8, 2) and record["plans"][0].shape == (3, 3, 2, 2)  # N, H + 1, M, D
    np.testing.assert_allclose([w.sum() for w in record["weights"]], 1.0, rtol=1e-5)
    assert not model.record_plans  # switched off again
    path = plot_floor_episode(record, tmp_path / "episode.png", n_panels=3)
    assert path.stat().st_size > 10_000


def test_the_frame_stack_agent_sees_what_vec_frame_stack_gives_in_training() -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    from sb3_dualsmc.common.evaluation import FrameStackAgent

    class Recorder:
        def __init__(self):
            self.seen = []

        def predict(self, obs, deterministic=False):
            self.seen.append(np.array(obs))
            return np.zeros((len(obs), 2), dtype=np.float32), None

    vec = VecFrameStack(make_vec_env(ENV_ID, n_envs=1, seed=3, env_kwargs={"max_episode_steps": 3}), 4)
    agent = FrameStackAgent(Recorder(), 4)
    obs, state, start = vec.reset(), None, np.ones(1, dtype=bool)
    raw_obs = np.array(obs[:, -4:])  # the newest frame is the raw observation
    for _ in range(5):  # crosses an episode boundary after 3 steps
        _, state = agent.predict(raw_obs, state, start)
        np.testing.assert_allclose(agent.model.seen[-1], obs)
        obs, _, done, _ = vec.step(np.zeros((1, 2), dtype=np.float32))
        raw_obs, start = np.array(obs[:, -4:]), done
    assert np.count_nonzero(agent.model.seen[3][0, :8]) == 0  # the new episode's stack starts from zeros
