from sb3_dualsmc.dualsmc.dualsmc import DualSMC
from sb3_dualsmc.dualsmc.policies import DualSMCPolicy, MlpPolicy

__all__ = ["DualSMC", "DualSMCPolicy", "MlpPolicy"]
