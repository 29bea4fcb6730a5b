"""Deterministic Bellman Residual Minimization (DBRM) for Stable-Baselines3."""

from sb3_dbrm.dbrm import DBRM
from sb3_dbrm.double_dqn import DoubleDQN
from sb3_dbrm.dsbrm import DSBRM
from sb3_dbrm.envs import register_envs
from sb3_dbrm.pnorm_dbrm import PNormDBRM

__version__ = "0.1.0"
__all__ = ["DBRM", "DSBRM", "DoubleDQN", "PNormDBRM", "__version__"]

register_envs()
