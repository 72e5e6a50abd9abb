"""POMDP domains of the DualSMC paper, registered with Gymnasium on import."""

import gymnasium
from dualsmc_envs.floor_positioning import MAX_EPISODE_STEPS, FloorPositioningEnv
from dualsmc_envs.wrappers import FullyObserved

__all__ = ["DOMAINS", "FloorPositioningEnv", "FullyObserved", "LightDark3DEnv", "ModifiedReacherEnv"]

#: The domains that importing this package registers.
DOMAINS = ("FloorPositioning-v0", "ModifiedReacher-v0", "LightDark3D-v0")

if "FloorPositioning-v0" not in gymnasium.registry:
    gymnasium.register(
        id="FloorPositioning-v0",
        entry_point="dualsmc_envs.floor_positioning:FloorPositioningEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

# MuJoCo domains register lazily (by entry-point string), so that importing the package does not import MuJoCo.
if "ModifiedReacher-v0" not in gymnasium.registry:
    gymnasium.register(
        id="ModifiedReacher-v0",
        entry_point="dualsmc_envs.modified_reacher:ModifiedReacherEnv",
        max_episode_steps=50,  # as Reacher-v5
    )
if "LightDark3D-v0" not in gymnasium.registry:
    gymnasium.register(
        id="LightDark3D-v0",
        entry_point="dualsmc_envs.light_dark:LightDark3DEnv",
        max_episode_steps=200,  # dualsmc_envs.light_dark.MAX_EPISODE_STEPS (that module imports MuJoCo)
    )


def __getattr__(name: str):  # lazy access to the MuJoCo environments' classes
    if name == "ModifiedReacherEnv":
        from dualsmc_envs.modified_reacher import ModifiedReacherEnv

        return ModifiedReacherEnv
    if name == "LightDark3DEnv":
        from dualsmc_envs.light_dark import LightDark3DEnv

        return LightDark3DEnv
    raise AttributeError(f"module 'dualsmc_envs' has no attribute {name!r}")
