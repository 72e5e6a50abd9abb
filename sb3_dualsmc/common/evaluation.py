"""
The held-out evaluation protocol for POMDP agents (the paper's floor-positioning tests).

:func:`evaluate_pomdp` runs a fixed set of seeded episodes, disjoint from training, with the agent acting through
``predict(obs, state, episode_start, deterministic)`` exactly as a user would, several episodes side by side in one
batched ``predict`` call. It reports the success rate (``info["is_success"]`` at the episode's last step, within the
time limit), the mean steps of
successful episodes, the rate of episodes that entered a −100 false target, and, for agents that expose a belief,
the filter RMSE ‖belief mean − true state‖ per time step averaged over episodes (the belief after weighting o_t
against s_t).
"""

import inspect
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from sb3_dualsmc.common.generators import EnvGenerators, mixed_seed

#: Held-out episodes use seeds HELD_OUT_SEED_OFFSET + i; training seeds are small integers, far below it.
HELD_OUT_SEED_OFFSET = 10_000_000
#: Validation episodes (choosing among checkpoints) use seeds VALIDATION_SEED_OFFSET + i, disjoint from both: a
#: checkpoint chosen on them is then measured on held-out episodes it was not chosen on.
VALIDATION_SEED_OFFSET = 20_000_000


@dataclass
class EvaluationResult:
    """
    :param n_episodes: episodes run
    :param success_rate: share of episodes that reached the true target (0-1)
    :param mean_steps: mean length of the successful episodes (NaN if none)
    :param false_target_rate: share of episodes that received a −100 reward at least once (a false target on the floor,
        a trap in the light-dark maze)
    :param mean_return: mean undiscounted return
    :param rmse_per_step: filter RMSE at each time step, averaged over the episodes still running (None without belief)
    :param mean_rmse: RMSE averaged over all steps of all episodes (None without belief)
    :param deterministic: whether the agent acted deterministically
    :param episode_generators: whether each episode drew the agent's noise from a generator of its own
        (:func:`episode_generator`: a stochastic agent whose ``predict`` takes a ``generator``, given ``agent_seed``)
        rather than from torch's global RNG
    """

    n_episodes: int
    success_rate: float
    mean_steps: float
    false_target_rate: float
    mean_return: float
    deterministic: bool
    rmse_per_step: list[float] | None = None
    mean_rmse: float | None = None
    episode_lengths: list[int] = field(default_factory=list)
    episode_successes: list[bool] = field(default_factory=list)
    episode_generators: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        rmse = f", filter RMSE {self.mean_rmse:.3f}" if self.mean_rmse is not None else ""
        mode = "deterministic" if self.deterministic else "stochastic"
        return (
            f"{self.n_episodes} episodes ({mode}): success {100 * self.success_rate:.1f} %, "
            f"steps {self.mean_steps:.1f}, false target {100 * self.false_target_rate:.1f} %, "
            f"return {self.mean_return:.1f}{rmse}"
        )


class FrameStackAgent:
    """
    Acts like a model trained under ``VecFrameStack(n_stack)`` on 1-D observations: the stacked observation (oldest
    first, zeros before the episode's first step) travels in ``predict``'s state.

    :param model: the trained SB3 model
    :param n_stack: frames stacked
    """

    def __init__(self, model: Any, n_stack: int) -> None:
        self.model, self.n_stack = model, n_stack

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        obs = np.asarray(obs, dtype=np.float32)
        if state is None:
            state = np.zeros((obs.shape[0], self.n_stack * obs.shape[-1]), dtype=np.float32)
        stacked = np.array(state, copy=True)
        if episode_start is not None:
            stacked[np.asarray(episode_start, dtype=bool)] = 0.0
        stacked = np.concatenate([stacked[:, obs.shape[-1] :], obs], axis=-1)
        action, _ = self.model.predict(stacked, deterministic=deterministic)
        return action, stacked


def _stack_observations(observations: list) -> np.ndarray | dict[str, np.ndarray]:
    """One batch from per-env observations: an array (n, ...), or for ``Dict`` spaces a dict of such arrays."""
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


def _set_observation(batch: np.ndarray | dict[str, np.ndarray], i: int, observation: Any) -> None:
    """Write env ``i``'s observation into the batch, in place."""
    if isinstance(batch, dict):
        for key, value in observation.items():
            batch[key][i] = value
    else:
        batch[i] = observation


def evaluate_pomdp(
    model: Any,
    env_id: str | Callable[[], gym.Env],
    n_episodes: int = 1000,
    deterministic: bool = False,
    seed_offset: int = HELD_OUT_SEED_OFFSET,
    batch_size: int = 50,
    progress_bar: bool = False,
    agent_seed: int | None = None,
) -> EvaluationResult:
    """
    Run ``n_episodes`` held-out episodes (seeds ``seed_offset + i``) and measure them.

    The filter RMSE at step t is ‖b̄_t − s_t‖, the mean of the belief after weighting o_t (the filter's estimate from
    o_1..o_t, which DualSMC exposes after each ``predict`` as ``last_belief_mean``, shape (n, D)) against the true
    state ``info["state"]`` at o_t. Agents without ``last_belief_mean`` get no RMSE.

    :param model: anything with SB3's ``predict(obs, state, episode_start, deterministic)``
    :param env_id: a Gymnasium id or a function that makes the environment
    :param n_episodes: number of episodes
    :param deterministic: act deterministically
    :param seed_offset: seed of the first episode
    :param batch_size: episodes run side by side (one batched ``predict`` per step)
    :param progress_bar: show a tqdm progress bar over episodes
    :param agent_seed: seed of the agent's own draws (stochastic actions, the filter's and the planner's noise), so
        that a stochastic evaluation is reproducible. An agent whose ``predict`` takes a ``generator`` (DualSMC) acting
        stochastically draws each episode's noise from a generator of its own, seeded by (``agent_seed``, the
        episode's index), so that no episode's noise depends on the episodes beside it or on ``batch_size``. Other
        agents draw from torch's global RNG, seeded by ``agent_seed`` for the run (the caller's RNG state is restored
        afterwards), where the batch's draws interleave and the results depend on ``batch_size`` too. None: the agent
        draws from the global RNG as it stands. (A deterministic DualSMC ``predict`` seeds each env's generator from
        its belief.) Either way the batched products' float rounding depends on the batch, and the planner can amplify
        it into another action some steps later, so an exact repetition needs the same ``batch_size``.
    """
    for name, value in (("n_episodes", n_episodes), ("batch_size", batch_size)):
        if not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if agent_seed is None:
        return _evaluate(model, env_id, n_episodes, deterministic, seed_offset, batch_size, progress_bar)
    episode_seed = agent_seed if not deterministic and accepts_generator(model) else None
    devices = list(range(th.cuda.device_count())) if th.cuda.is_available() else []
    with th.random.fork_rng(devices=devices):
        th.manual_seed(agent_seed)
        return _evaluate(model, env_id, n_episodes, deterministic, seed_offset, batch_size, progress_bar, episode_seed)


def accepts_generator(model: Any) -> bool:
    """Whether ``model.predict`` takes a ``generator`` (per-env random draws, as :meth:`DualSMC.predict`)."""
    try:
        return "generator" in inspect.signature(model.predict).parameters
    except (AttributeError, TypeError, ValueError):
        return False


def episode_generator(agent_seed: int, episode: int, device: th.device | str = "cpu") -> th.Generator:
    """The generator of held-out episode ``episode`` (its index, from 0) under ``agent_seed``: seeded by
    SeedSequence([agent_seed, episode]), so each episode's draws are its own."""
    return th.Generator(device=device).manual_seed(mixed_seed(agent_seed, episode))


def _evaluate(
    model: Any,
    env_id: str | Callable[[], gym.Env],
    n_episodes: int,
    deterministic: bool,
    seed_offset: int,
    batch_size: int,
    progress_bar: bool,
    episode_seed: int | None = None,
) -> EvaluationResult:
    """:func:`evaluate_pomdp` on the RNG as it stands, or, with ``episode_seed``, each episode on its own generator
    (:func:`episode_generator`), handed to ``predict`` as an ``EnvGenerators`` of the batch's slots."""
    make = (lambda: gym.make(env_id)) if isinstance(env_id, str) else env_id
    lengths = np.zeros(n_episodes, dtype=int)
    successes = np.zeros(n_episodes, dtype=bool)
    false_hits = np.zeros(n_episodes, dtype=bool)
    returns = np.zeros(n_episodes)
    rmse_sum: list[float] = []
    rmse_count: list[int] = []
    has_belief = True
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes, desc="evaluating")
    n_slots = max(1, min(batch_size, n_episodes))
    envs = [make() for _ in range(n_slots)]
    # Each slot runs episodes one after another: when its episode ends, the next unstarted one (in seed order) takes
    # its place with episode_start = True, so that every predict call acts for a full batch of running episodes.
    episode = np.full(n_slots, -1)  # the episode each slot runs (-1: none left)
    obs_list: list = []  # arrays, or dicts of arrays for Dict spaces
    true_states: list[np.ndarray | None] = []
    next_episode = 0
    slot_generators: list[th.Generator] = []
    device = getattr(model, "device", "cpu")
    try:
        for i in range(n_slots):
            obs, info = envs[i].reset(seed=seed_offset + next_episode)
            if episode_seed is not None:
                slot_generators.append(episode_generator(episode_seed, next_episode, device))
            episode[i] = next_episode
            next_episode += 1
            obs_list.append(obs)
            true_states.append(info.get("state"))
        obs = _stack_observations(obs_list)
        true_state = np.stack(true_states) if all(s is not None for s in true_states) else None
        state, episode_start = None, np.ones(n_slots, dtype=bool)
        draws = {"generator": EnvGenerators(slot_generators)} if slot_generators else {}
        while (episode >= 0).any():
            actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic, **draws)
            episode_start = np.zeros(n_slots, dtype=bool)
            means = getattr(model, "last_belief_mean", None)
            has_belief = has_belief and means is not None and true_state is not None
            for i in np.flatnonzero(episode >= 0):
                e = episode[i]
                if has_belief:
                    t = lengths[e]
                    while len(rmse_sum) <= t:
                        rmse_sum.append(0.0)
                        rmse_count.append(0)
                    rmse_sum[t] += float(np.linalg.norm(means[i] - true_state[i]))
                    rmse_count[t] += 1
                o, r, terminated, truncated, info = envs[i].step(actions[i])
                _set_observation(obs, i, o)
                if true_state is not None:
                    if "state" not in info:
                        raise KeyError("the environment's step() info has no 'state' although reset() gave one")
                    true_state[i] = info["state"]
                lengths[e] += 1
                returns[e] += r
                false_hits[e] |= r <= -100
                if terminated or truncated:
                    # the episode's last info decides, as SB3's Monitor and EvalCallback read it (a Reacher fingertip
                    # that touched the target once and left is no success)
                    successes[e] = bool(info.get("is_success", False))
                    if bar is not None:
                        bar.update(1)
                    if next_episode < n_episodes:
                        o, info = envs[i].reset(seed=seed_offset + next_episode)
                        _set_observation(obs, i, o)
                        if true_state is not None:
                            true_state[i] = info["state"]
                        episode[i] = next_episode
                        episode_start[i] = True
                        if draws:  # the slot's next episode draws from its own generator
                            draws["generator"].generators[i] = episode_generator(episode_seed, next_episode, device)
                        next_episode += 1
                    else:
                        episode[i] = -1  # idle: still in the batch, its actions ignored
    finally:
        for env in envs:
            env.close()
        if bar is not None:
            bar.close()
    rmse = [s / c for s, c in zip(rmse_sum, rmse_count, strict=True)] if has_belief and rmse_count else None
    return EvaluationResult(
        n_episodes=n_episodes,
        success_rate=float(successes.mean()),
        mean_steps=float(lengths[successes].mean()) if successes.any() else float("nan"),
        false_target_rate=float(np.mean(false_hits)),
        mean_return=float(np.mean(returns)),
        deterministic=deterministic,
        rmse_per_step=rmse,
        mean_rmse=float(sum(rmse_sum) / sum(rmse_count)) if rmse else None,
        episode_lengths=lengths.tolist(),
        episode_successes=successes.tolist(),
        episode_generators=bool(slot_generators),
    )
