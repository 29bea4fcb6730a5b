"""Off-policy training from a fixed dataset (thesis Section 4.3): collect transitions once, train on them."""

from sb3_dbrm.offline.collect import collect_dataset
from sb3_dbrm.offline.dataset import DatasetError, TransitionDataset, to_replay_buffer
from sb3_dbrm.offline.training import train_offline

__all__ = ["DatasetError", "TransitionDataset", "collect_dataset", "to_replay_buffer", "train_offline"]
