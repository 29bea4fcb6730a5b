"""Gymnasium wrappers of the thesis's experiments, and the double sampling of DSBRM."""

from sb3_dbrm.wrappers.double_sample import SECOND_SAMPLE_KEY, DoubleSampleWrapper, register_step_state
from sb3_dbrm.wrappers.random_action import RandomActionWrapper

__all__ = ["SECOND_SAMPLE_KEY", "DoubleSampleWrapper", "RandomActionWrapper", "register_step_state"]
