"""DBRM policies: DQN's Q-network (and its Q-head options) and optimizer, without a target network."""

from typing import Any

import torch as th
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_dbrm.common.heads import QHeadPolicy


class DBRMPolicy(QHeadPolicy):
    """
    Q-network policy for DBRM: the same network and optimizer as DQN's policy, and no target network.

    DBRM minimizes L_D(f; f) with the gradient flowing through both sides of the residual, so the
    frozen copy f⁻ that DQN keeps has no role; not building it saves its memory and its updates.
    The policy's own defaults are the thesis's network (Section 4.1.2): two hidden layers of 64 units with tanh,
    Adam, no Q-head; :class:`~sb3_dbrm.DBRM` asks for a dueling head on it when given no ``policy_kwargs``
    (:data:`~sb3_dbrm.dbrm.dbrm.DEFAULT_POLICY_KWARGS`).
    Adam runs its fused implementation unless ``optimizer_kwargs`` are given: the same update rule,
    computed in one kernel instead of several per parameter, which matters for networks this small.
    The Q-head options of :class:`~sb3_dbrm.common.heads.QHeadPolicy` apply (``dueling``, ``head_net_arch``,
    ``head_activation_fn``, ``head_init``; off by default): ``policy_kwargs=dict(dueling=True)``.
    Takes the same arguments as :class:`~sb3_dbrm.common.heads.QHeadPolicy`.
    """

    def __init__(
        self,
        *args: Any,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ):
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            optimizer_kwargs = {"fused": True}
        super().__init__(
            *args,
            net_arch=net_arch,
            activation_fn=activation_fn,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            **kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        """
        Create the Q-network and its optimizer.

        :param lr_schedule: learning-rate schedule; ``lr_schedule(1)`` is the initial learning rate
        """
        self.q_net = self.make_q_net()
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.parameters(),
            lr=lr_schedule(1),
            **self.optimizer_kwargs,
        )


MlpPolicy = DBRMPolicy


class CnnPolicy(DBRMPolicy):
    """DBRM policy for image observations (NatureCNN features); arguments as :class:`DBRMPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type = NatureCNN, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(DBRMPolicy):
    """DBRM policy for dict observations (CombinedExtractor features); arguments as :class:`DBRMPolicy`."""

    def __init__(self, *args: Any, features_extractor_class: type = CombinedExtractor, **kwargs: Any):
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
