"""Wrappers for the POMDP domains."""

from typing import Any

import gymnasium as gym
import numpy as np


class FullyObserved(gym.Wrapper):
    """
    Replace the observation by the true state ``info["state"]`` (the observation space becomes the env's
    ``state_space``): the fully observed version of a domain, for the paper's full-observation sanity check
    (``DualSMC(..., full_observation=True)``) and for baselines given the true state.

    :param env: an environment that reports ``info["state"]`` and has a ``state_space`` attribute
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = env.get_wrapper_attr("state_space")

    def _state(self, info: dict[str, Any]) -> np.ndarray:
        if "state" not in info:
            raise ValueError("FullyObserved needs the true state in info['state']")
        return np.asarray(info["state"], dtype=self.observation_space.dtype)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        _, info = self.env.reset(**kwargs)
        return self._state(info), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._state(info), float(reward), terminated, truncated, info
