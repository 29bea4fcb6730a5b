from sb3_dbrm.dbrm.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_dbrm.pnorm_dbrm.pnorm_dbrm import PNormDBRM

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "PNormDBRM"]
