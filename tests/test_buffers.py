"""The belief replay buffer: what a sample carries, and its n-step returns."""

import numpy as np
import pytest
from gymnasium import spaces

from sb3_dualsmc.common.buffers import BeliefReplayBuffer

D, K, M = 2, 3, 2


def filled_buffer(n_steps: int, rewards: list[float], dones: list[bool], timeouts: list[bool] | None = None, gamma=0.5):
    """One env; transition t has reward rewards[t], true state (t, t) and next state (t + 1, t + 1)."""
    buffer = BeliefReplayBuffer(
        50,
        spaces.Box(-np.inf, np.inf, (4,), np.float32),
        spaces.Box(-1, 1, (2,), np.float32),
        device="cpu",
        state_dim=D,
        n_particles=K,
        top_m=M,
        lstm_shape=(1, 3),
        n_steps=n_steps,
        gamma=gamma,
    )
    timeouts = timeouts or [False] * len(rewards)
    for t, (reward, done, timeout) in enumerate(zip(rewards, dones, timeouts, strict=True)):
        fields = {
            "states": np.full((1, D), t),
            "next_states": np.full((1, D), t + 1),
            "particles": np.zeros((1, K, D)),
            "belief_mean": np.full((1, D), t),
            "top_states": np.zeros((1, M, D)),
            "top_weights": np.zeros((1, M)),
            "hidden_h": np.zeros((1, 1, 3)),
            "hidden_c": np.zeros((1, 1, 3)),
            "next_belief_mean": np.full((1, D), t + 1),
            "next_top_states": np.full((1, M, D), t + 1),
            "next_top_weights": np.zeros((1, M)),
        }
        buffer.stage(**fields)
        obs = np.full((1, 4), t, dtype=np.float32)
        info = {"TimeLimit.truncated": timeout}
        buffer.add(obs, obs + 1, np.zeros((1, 2)), np.array([reward]), np.array([done or timeout]), [info])
    return buffer


def test_one_step_samples_are_the_stored_transition_with_discount_gamma() -> None:
    buffer = filled_buffer(1, [1.0, 2.0, 3.0], [False, False, True])
    data = buffer._get_samples(np.array([0, 1, 2]))
    np.testing.assert_allclose(data.rewards.squeeze(-1), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(data.discounts.squeeze(-1), [0.5, 0.5, 0.5])
    np.testing.assert_allclose(data.next_states[:, 0], [1, 2, 3])
    np.testing.assert_allclose(data.dones.squeeze(-1), [0, 0, 1])
    np.testing.assert_allclose(data.step_rewards, data.rewards)
    np.testing.assert_allclose(data.step_next_states, data.next_states)


def test_n_step_returns_discount_the_next_rewards_and_stop_at_the_episode_end() -> None:
    # episode 1: t = 0..3, terminal at t = 3; episode 2: t = 4..6 (the newest transition is t = 6)
    rewards = [1.0, 2.0, 4.0, 8.0, 1.0, 1.0, 1.0]
    buffer = filled_buffer(3, rewards, [False, False, False, True, False, False, False])
    data = buffer._get_samples(np.array([0, 1, 2, 3, 4, 6]))
    # t=0: 1 + .5·2 + .25·4; t=1: 2 + .5·4 + .25·8 (reaches the terminal); t=2: 4 + .5·8 (cut at the terminal)
    np.testing.assert_allclose(data.rewards.squeeze(-1), [3.0, 6.0, 8.0, 8.0, 1.75, 1.0])
    np.testing.assert_allclose(data.discounts.squeeze(-1), [0.125, 0.125, 0.25, 0.5, 0.125, 0.5])
    # the bootstrap point is the window's last transition: its next state, next belief and done flag
    np.testing.assert_allclose(data.next_states[:, 0], [3, 4, 4, 4, 7, 7])
    np.testing.assert_allclose(data.next_belief_mean[:, 0], [3, 4, 4, 4, 7, 7])
    np.testing.assert_allclose(data.next_observations[:, 0], [3, 4, 4, 4, 7, 7])
    np.testing.assert_allclose(data.dones.squeeze(-1), [0, 1, 1, 1, 0, 0])
    # what the sample starts from stays the first transition's
    np.testing.assert_allclose(data.states[:, 0], [0, 1, 2, 3, 4, 6])
    np.testing.assert_allclose(data.observations[:, 0], [0, 1, 2, 3, 4, 6])


def test_n_step_samples_still_carry_the_one_step_transition_for_the_transition_model() -> None:
    # T_ψ(s' | s, a) and its reward head model one env step, whatever the critic's n is
    rewards = [1.0, 2.0, 4.0, 8.0, 1.0, 1.0, 1.0]
    buffer = filled_buffer(3, rewards, [False, False, False, True, False, False, False])
    batch = np.array([0, 1, 2, 3, 4, 6])
    data = buffer._get_samples(batch)
    np.testing.assert_allclose(data.step_rewards.squeeze(-1), np.array(rewards)[batch])
    np.testing.assert_allclose(data.step_next_states[:, 0], batch + 1)
    np.testing.assert_allclose(data.next_states[:, 0], [3, 4, 4, 4, 7, 7])  # the critic's bootstrap point differs


def test_a_truncated_window_bootstraps_from_the_truncation() -> None:
    buffer = filled_buffer(3, [1.0, 1.0, 1.0, 1.0], [False] * 4, timeouts=[False, True, False, False])
    data = buffer._get_samples(np.array([0]))
    assert float(data.rewards) == pytest.approx(1.5) and float(data.discounts) == pytest.approx(0.25)
    assert float(data.dones) == 0.0 and float(data.next_states[0, 0]) == 2.0


def test_n_steps_must_be_a_positive_integer() -> None:
    with pytest.raises(ValueError, match="n_steps"):
        filled_buffer(0, [1.0], [False])
