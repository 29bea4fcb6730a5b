from sb3_dbrm.dbrm.dbrm import DBRM
from sb3_dbrm.dbrm.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["DBRM", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
