"""DualSMC (IJCAI 2020) as a Stable-Baselines3 extension; importing it registers the paper's POMDP domains."""

import dualsmc_envs  # noqa: F401  (registers FloorPositioning-v0 and the other domains with Gymnasium)

from sb3_dualsmc.dualsmc import DualSMC, DualSMCPolicy, MlpPolicy
from sb3_dualsmc.version import __version__

__all__ = ["DualSMC", "DualSMCPolicy", "MlpPolicy", "__version__"]
