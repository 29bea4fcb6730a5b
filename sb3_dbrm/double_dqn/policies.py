"""Double DQN's policies: SB3's DQN policies with the Q-head options of :class:`~sb3_dbrm.common.heads.QHeadPolicy`."""

from typing import Any

from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN

from sb3_dbrm.common.heads import QHeadPolicy

MlpPolicy = QHeadPolicy


class CnnPolicy(QHeadPolicy):
    """Policy for image observations (NatureCNN features); arguments as :class:`~sb3_dbrm.common.heads.QHeadPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type = NatureCNN, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(QHeadPolicy):
    """Policy for dict observations (CombinedExtractor features); arguments as :class:`~sb3_dbrm.common.heads.QHeadPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type = CombinedExtractor, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
