from sb3_dbrm.double_dqn.double_dqn import DoubleDQN
from sb3_dbrm.double_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["CnnPolicy", "DoubleDQN", "MlpPolicy", "MultiInputPolicy"]
