"""A replay buffer that also stores, per transition, what the DualSMC updates need of the belief and the true state."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class BeliefReplayBufferSamples(NamedTuple):
    """A batch of B transitions; shapes in brackets."""

    observations: th.Tensor | dict[str, th.Tensor]  # o_t (B, obs_dim), or a dict of (B, ...) (images stay uint8)
    actions: th.Tensor  # a_t, scaled to [-1, 1] (B, A)
    next_observations: th.Tensor | dict[str, th.Tensor]  # o_{t+1}
    dones: th.Tensor  # terminal, not truncated, at the return's end (B, 1)
    rewards: th.Tensor  # the n-step return r_t + … + γ^{k−1} r_{t+k−1} (n = 1: r_t) (B, 1)
    states: th.Tensor  # true s_t (B, D)
    next_states: th.Tensor  # true state at the return's end, s_{t+k} (n = 1: s_{t+1}) (B, D)
    particles: th.Tensor  # the filter's particles weighted by o_t, before resampling (B, K, D)
    belief_mean: th.Tensor  # (B, D)
    top_states: th.Tensor  # (B, M, D)
    top_weights: th.Tensor  # (B, M)
    hidden_h: th.Tensor  # LSTM state fed into Z with o_t (B, layers, hidden)
    hidden_c: th.Tensor  # (B, layers, hidden)
    next_belief_mean: th.Tensor  # the belief after o_{t+1} (B, D)
    next_top_states: th.Tensor  # (B, M, D)
    next_top_weights: th.Tensor  # (B, M)
    discounts: th.Tensor  # the discount of the bootstrapped value: γ^k for an n-step return of k ≤ n transitions (B, 1)
    # The one-step transition (s_t, a_t, r_t, s_{t+1}) whatever n is: what the transition model and its reward head
    # learn from (the fields above serve the critic's n-step target).
    step_rewards: th.Tensor  # r_t (B, 1)
    step_next_states: th.Tensor  # true s_{t+1} (B, D)


#: The fields that an n-step sample takes from its last transition (the bootstrap point) instead of its first
NEXT_FIELDS = ("next_states", "next_belief_mean", "next_top_states", "next_top_weights")

BELIEF_FIELDS = (
    "states",
    "next_states",
    "particles",
    "belief_mean",
    "top_states",
    "top_weights",
    "hidden_h",
    "hidden_c",
    "next_belief_mean",
    "next_top_states",
    "next_top_weights",
)


class _BeliefFields:
    """
    The belief fields of :class:`BeliefReplayBufferSamples` (float32 arrays beside SB3's), their staging, and the
    sampling shared by :class:`BeliefReplayBuffer` and :class:`BeliefDictReplayBuffer`, which differ only in how they
    slice observations (:meth:`_observation_batch`). Put before SB3's buffer class in the bases.
    """

    buffer_size: int
    n_envs: int
    pos: int
    to_torch: Any
    observations: Any
    next_observations: Any
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    timeouts: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        state_dim: int,
        n_particles: int,
        top_m: int,
        lstm_shape: tuple[int, int],
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        if not (isinstance(n_steps, int | np.integer) and n_steps >= 1):
            raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
        self.n_steps, self.gamma = int(n_steps), float(gamma)
        if optimize_memory_usage:
            raise ValueError(f"{type(self).__name__} does not support optimize_memory_usage=True")
        super().__init__(buffer_size, observation_space, action_space, device, n_envs, False, handle_timeout_termination)
        size, e = self.buffer_size, self.n_envs
        shapes = {
            "states": (state_dim,),
            "next_states": (state_dim,),
            "particles": (n_particles, state_dim),
            "belief_mean": (state_dim,),
            "top_states": (top_m, state_dim),
            "top_weights": (top_m,),
            "hidden_h": tuple(lstm_shape),
            "hidden_c": tuple(lstm_shape),
            "next_belief_mean": (state_dim,),
            "next_top_states": (top_m, state_dim),
            "next_top_weights": (top_m,),
        }
        self.belief_shapes = shapes
        for name, shape in shapes.items():
            setattr(self, name, np.zeros((size, e, *shape), dtype=np.float32))
        self._staged = False

    def stage(self, **fields: np.ndarray) -> None:
        """Write the belief fields of the transitions about to be added (each of shape (n_envs, ...))."""
        missing = set(BELIEF_FIELDS) - set(fields)
        if missing:
            raise ValueError(f"Missing belief fields: {sorted(missing)}")
        for name in BELIEF_FIELDS:
            value = np.asarray(fields[name], dtype=np.float32)
            expected = (self.n_envs, *self.belief_shapes[name])
            if value.shape != expected:
                raise ValueError(f"Belief field {name!r} has shape {value.shape}, expected {expected}")
            getattr(self, name)[self.pos] = value
        self._staged = True

    def add(self, obs: Any, next_obs: Any, action: Any, reward: Any, done: Any, infos: list[dict[str, Any]]) -> None:
        if not self._staged:
            raise RuntimeError(f"{type(self).__name__}.add() called before stage(): the transition's belief is missing")
        self._staged = False
        super().add(obs, next_obs, action, reward, done, infos)

    def end_windows_at_newest(self) -> None:
        """
        The envs are about to be reset mid-episode (``learn`` resets them on a new start and after a load): their newest
        transitions end the episodes recorded so far, so n-step windows must stop there instead of running into the next
        episode. They are marked as truncations (their value still bootstraps from their own next state); a terminal
        one stays terminal.
        """
        if self.pos == 0 and not self.full:
            return
        last = (self.pos - 1) % self.buffer_size
        self.timeouts[last] = self._ending_windows(last)

    def _ending_windows(self, index: int) -> np.ndarray:
        """``timeouts[index]`` with every non-terminal transition there marked as a truncation (n-step windows end)."""
        return np.logical_or(self.timeouts[index], np.logical_not(self.dones[index]))

    def _observation_batch(self, store: Any, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None) -> Any:
        raise NotImplementedError

    def _n_step_returns(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        The n-step return r_t + γ r_{t+1} + … + γ^{k−1} r_{t+k−1} of each sampled transition, cut at the first
        termination or truncation (k ≤ n), as SB3's ``NStepReplayBuffer``; returns it (B, 1), the index of its last
        transition (B,), the bootstrap discount γ^k (B, 1) and the one-step reward r_t (B, 1).
        """
        # the newest transition ends every window, so no window runs into older data that pos is about to overwrite
        last_valid = self.pos - 1
        saved = self.timeouts[last_valid].copy()
        self.timeouts[last_valid] = self._ending_windows(last_valid)
        try:
            indices = (batch_inds[:, None] + np.arange(self.n_steps)[None]) % self.buffer_size  # (B, n)
            ends = np.logical_or(self.dones[indices, env_indices[:, None]], self.timeouts[indices, env_indices[:, None]])
            end = np.where(ends.any(axis=1), ends.argmax(axis=1), self.n_steps - 1)  # (B,)
        finally:
            self.timeouts[last_valid] = saved
        mask = np.arange(self.n_steps)[None] <= end[:, None]
        rewards = self._normalize_reward(self.rewards[indices, env_indices[:, None]], env)
        discounts = self.gamma ** np.arange(self.n_steps, dtype=np.float32)[None]
        returns = (rewards * discounts * mask).sum(axis=1, keepdims=True)
        return returns, (batch_inds + end) % self.buffer_size, self.gamma ** (end + 1.0).reshape(-1, 1), rewards[:, :1]

    def sample_indices(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """
        The slots and envs of a batch, drawn from NumPy's global RNG exactly as ``sample`` draws them (SB3's uniform
        slot over the written rows, then one env per slot), so that :meth:`samples_at` of them is ``sample``'s batch.

        :param batch_size: B
        :return: slot indices (B,) and env indices (B,)
        """
        upper_bound = self.buffer_size if self.full else self.pos
        batch_inds = np.random.randint(0, upper_bound, size=batch_size)
        return batch_inds, np.random.randint(0, high=self.n_envs, size=(batch_size,))

    def samples_at(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> BeliefReplayBufferSamples:
        """The transitions at the given slots (B,) and envs (B,), e.g. of :meth:`sample_indices` drawn elsewhere."""
        if batch_inds.shape != env_indices.shape:
            raise ValueError(f"slot indices of shape {batch_inds.shape} and env indices of shape {env_indices.shape}")
        return self._get_samples(batch_inds, env, env_indices)

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None, env_indices: np.ndarray | None = None
    ) -> BeliefReplayBufferSamples:
        if env_indices is None:
            env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        rewards, last, discounts, step_rewards = self._n_step_returns(batch_inds, env_indices, env)  # n = 1: r_t, t, γ
        dones = self.dones[last, env_indices] * (1 - self.timeouts[last, env_indices])
        return BeliefReplayBufferSamples(
            self._observation_batch(self.observations, batch_inds, env_indices, env),
            self.to_torch(self.actions[batch_inds, env_indices]),
            self._observation_batch(self.next_observations, last, env_indices, env),
            self.to_torch(dones.reshape(-1, 1)),
            self.to_torch(rewards.astype(np.float32)),
            *(
                self.to_torch(getattr(self, name)[last if name in NEXT_FIELDS else batch_inds, env_indices])
                for name in BELIEF_FIELDS
            ),
            self.to_torch(discounts.astype(np.float32)),
            self.to_torch(step_rewards.astype(np.float32)),
            self.to_torch(self.next_states[batch_inds, env_indices]),
        )


class BeliefReplayBuffer(_BeliefFields, ReplayBuffer):
    """
    SB3's ``ReplayBuffer`` plus the belief fields of :class:`BeliefReplayBufferSamples`, stored as float32.

    Write the belief of the current transitions with :meth:`stage` before SB3 calls :meth:`add` (which advances
    ``pos``); ``add`` refuses a transition whose belief was not staged.

    :param buffer_size: maximum number of transitions (over all envs)
    :param observation_space: the observation space
    :param action_space: the action space
    :param device: where sampled batches go
    :param n_envs: number of parallel environments
    :param optimize_memory_usage: not supported (the belief fields have no ``next`` counterpart to share)
    :param handle_timeout_termination: treat truncations as non-terminal (SB3's default)
    :param state_dim: D, the size of the true state
    :param n_particles: K
    :param top_m: M
    :param lstm_shape: (layers, hidden) of the observation model's LSTM
    :param n_steps: n of the n-step returns that samples carry (1: one-step TD targets); the next observation, next
        state and next belief of a sample are those at its return's end
    :param gamma: the discount of the n-step returns
    """

    def _observation_batch(
        self, store: np.ndarray, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> th.Tensor:
        return self.to_torch(self._normalize_obs(store[batch_inds, env_indices, :], env))


class BeliefDictReplayBuffer(_BeliefFields, DictReplayBuffer):
    """
    SB3's ``DictReplayBuffer`` (each observation key stored with its own dtype: images as uint8) plus the belief fields
    of :class:`BeliefReplayBufferSamples`; same parameters and staging as :class:`BeliefReplayBuffer`.
    """

    def _observation_batch(
        self, store: dict[str, np.ndarray], batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None
    ) -> dict[str, th.Tensor]:
        batch = self._normalize_obs({key: obs[batch_inds, env_indices] for key, obs in store.items()}, env)
        return {key: self.to_torch(obs) for key, obs in batch.items()}
