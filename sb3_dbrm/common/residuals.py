"""The Bellman residual δ of a Q-network on a batch of transitions, shared by every algorithm and callback."""

from typing import Protocol

import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs
from torch import nn


def joint_q_values(q_net: nn.Module, observations: PyTorchObs, next_observations: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
    """
    Q(s, ·) and Q(s', ·) of one network in a single forward pass over the concatenated batch.

    One pass of 2B rows costs less than two passes of B rows. Layers that mix rows (batch norm in
    training mode) see the joint batch.

    :param q_net: network mapping observations to one value per action
    :param observations: batch of observations s (a tensor or a dict of tensors)
    :param next_observations: batch of next observations s', same structure as ``observations``
    :return: ``(q_values, next_q_values)``, each of shape (batch, n_actions)
    """
    if isinstance(observations, dict):
        assert isinstance(next_observations, dict)
        batch_size = next(iter(observations.values())).shape[0]
        joint: PyTorchObs = {key: th.cat([observations[key], next_observations[key]]) for key in observations}
    else:
        assert isinstance(next_observations, th.Tensor)
        batch_size = observations.shape[0]
        joint = th.cat([observations, next_observations])
    q_all = q_net(joint)
    return q_all[:batch_size], q_all[batch_size:]


class Transitions(Protocol):
    """What δ reads of a batch: SB3's ``ReplayBufferSamples`` and ``DictReplayBufferSamples``, DSBRM's batches."""

    @property
    def rewards(self) -> th.Tensor: ...

    @property
    def dones(self) -> th.Tensor: ...

    @property
    def discounts(self) -> th.Tensor | None: ...


def bellman_residuals(
    current_q: th.Tensor,
    next_q_values: th.Tensor,
    replay_data: Transitions,
    gamma: float,
    residual_weight: float | th.Tensor = 1.0,
) -> th.Tensor:
    """
    δ = f(s, a) - r - γ (1 - done) max_a' f(s', a'), the residual inside L_D(f; f) (thesis Eq. 2.4).

    :param current_q: Q(s, a) of the batch's actions, shape (batch, 1)
    :param next_q_values: Q(s', ·) of shape (batch, n_actions), from the same network for L_D(f; f)
    :param replay_data: the batch (actions, rewards, dones and, for n-step returns, discounts)
    :param gamma: discount factor, used when the batch carries no per-sample discounts
    :param residual_weight: β of Baird's residual algorithm: the gradient through max_a' f(s', a') is
        scaled by β (1: full residual gradient, DBRM; 0: semi-gradient). The value of δ does not depend on β.
        A tensor (shape (batch, 1)) gives each transition its own β: the fleet engine's members.
    :return: δ of shape (batch, 1)
    """
    discounts = replay_data.discounts if replay_data.discounts is not None else gamma
    next_v = next_q_values.max(dim=1, keepdim=True).values
    if isinstance(residual_weight, th.Tensor) or residual_weight != 1.0:
        next_v = residual_weight * next_v + (1.0 - residual_weight) * next_v.detach()
    return current_q - replay_data.rewards - (1 - replay_data.dones) * discounts * next_v
