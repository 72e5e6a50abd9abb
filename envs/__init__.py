"""POMDP domains of the DualSMC paper, registered with Gymnasium on import."""

import gymnasium
from dualsmc_envs.floor_positioning import MAX_EPISODE_STEPS, FloorPositioningEnv
from dualsmc_envs.wrappers import FullyObserved

__all__ = ["FloorPositioningEnv", "FullyObserved"]

if "FloorPositioning-v0" not in gymnasium.registry:
    gymnasium.register(
        id="FloorPositioning-v0",
        entry_point="dualsmc_envs.floor_positioning:FloorPositioningEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )
