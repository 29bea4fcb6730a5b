"""Gymnasium wrappers of the thesis's experiments."""

from sb3_dbrm.wrappers.random_action import RandomActionWrapper

__all__ = ["RandomActionWrapper"]
