from sb3_dbrm.dbrm.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_dbrm.dsbrm.dsbrm import DSBRM

__all__ = ["DSBRM", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
