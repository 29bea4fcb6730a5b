"""
K MLP Q-networks as stacked tensors (their Adams: :mod:`sb3_dbrm.fleet.adam`).

Idiom: fastpbrl's vectorized linear layer. Layer l of every member is one tensor of shape (K, in, out)
(biases (K, 1, out)), so a forward pass is one batched matrix product per layer. All of them are views of one
flat, padded buffer, so that elementwise passes over every parameter (Adam, target updates) are one kernel call
that treats every member alike.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import torch as th
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_dbrm.fleet.adam import ALIGNMENT, StackedAdam, clip_member_grad_norms

__all__ = ["StackedAdam", "StackedHead", "StackedQNetwork", "clip_member_grad_norms", "member_linears"]


@dataclass(frozen=True)
class StackedHead:
    """
    The Q-head of :class:`~sb3_dbrm.common.heads.QHeadNetwork` (Baselines' ``deepq`` head) on top of the trunk.

    :param trunk_layers: the trunk's linear layers (each followed by the trunk's activation)
    :param stream_layers: the linear layers of each stream (the head's activation between them)
    :param dueling: a state-value stream beside the action scores: Q = V + A - mean_a A
    :param activation_fn: the streams' activation
    """

    trunk_layers: int
    stream_layers: int
    dueling: bool
    activation_fn: type[nn.Module]


def _padded(n: int) -> int:
    return -(-n // ALIGNMENT) * ALIGNMENT


def member_linears(q_net: QNetwork) -> list[nn.Linear]:
    """An SB3 Q-network's linear layers in ``q_net.parameters()`` order (``QNetwork`` or ``QHeadNetwork``)."""
    return [module for module in q_net.modules() if isinstance(module, nn.Linear)]


class StackedQNetwork(nn.Module):
    """
    K Q-networks of one architecture: SB3's ``QNetwork`` MLP (linear layers with an activation between them),
    or with ``head`` the dueling / deep Q-head of :class:`~sb3_dbrm.common.heads.QHeadNetwork`.

    :param n_members: K
    :param layer_sizes: input size, hidden sizes, output size (number of actions); with ``head``, the
        (in, out) sizes of every linear layer in SB3's parameter order (trunk, action scores, state value)
    :param activation_fn: the activation between layers (an elementwise ``nn.Module`` class, e.g. ``nn.Tanh``)
    :param device: where the parameters live
    :param head: the Q-head's layout, or ``None`` for the plain MLP
    """

    def __init__(
        self,
        n_members: int,
        layer_sizes: Sequence[int] | Sequence[tuple[int, int]],
        activation_fn: type[nn.Module],
        device: th.device | str = "cpu",
        head: StackedHead | None = None,
    ) -> None:
        super().__init__()
        self.n_members = n_members
        self.head = head
        if head is None:
            self.layer_sizes = [int(size) for size in layer_sizes]  # type: ignore[arg-type]
            self.shapes = list(zip(self.layer_sizes[:-1], self.layer_sizes[1:], strict=True))
        else:
            self.shapes = [(int(n_in), int(n_out)) for n_in, n_out in layer_sizes]  # type: ignore[misc]
            self.layer_sizes = [self.shapes[0][0]]
            expected = head.trunk_layers + head.stream_layers * (2 if head.dueling else 1)
            if len(self.shapes) != expected:
                raise ValueError(f"the head {head} has {expected} linear layers, not {len(self.shapes)}")
        # every parameter is a view of one flat buffer, each starting on a cache line and the whole a multiple of
        # any CPU vector width: an elementwise kernel over it (Adam) then takes the same vector path for every
        # member, wherever the member sits, so a member's numbers do not depend on the fleet's size
        shapes = [shape for n_in, n_out in self.shapes for shape in ((n_members, n_in, n_out), (n_members, 1, n_out))]
        offsets, end = [], 0
        for shape in shapes:
            offsets.append(end)
            end += _padded(shape[0] * shape[1] * shape[2])
        self.storage = th.zeros(end, device=device)
        self.grad_storage: th.Tensor | None = None
        views = [self.storage[at : at + a * b * c] for at, (a, b, c) in zip(offsets, shapes, strict=True)]
        # a weight is (K, in, out), laid out in memory as K of SB3's (out, in) matrices (a transposed view): the
        # batched products then read it as SB3's ``F.linear`` reads its weight, and give its numbers bit for bit
        # (laid out (in, out), an output layer of a few columns and the first layer's weight gradient round
        # differently, and run slower)
        weights = [
            view.view(k, n_out, n_in).transpose(1, 2) for view, (k, n_in, n_out) in zip(views[0::2], shapes[0::2], strict=True)
        ]
        self.weights = nn.ParameterList([nn.Parameter(view) for view in weights])
        self.biases = nn.ParameterList(
            [nn.Parameter(view.view(shape)) for view, shape in zip(views[1::2], shapes[1::2], strict=True)]
        )
        self.activation = activation_fn()
        self.head_activation = head.activation_fn() if head is not None else None

    def stacked_parameters(self) -> list[th.Tensor]:
        """The parameters in SB3's ``q_net.parameters()`` order: weight then bias of each layer, each (K, ...)."""
        return [tensor for pair in zip(self.weights, self.biases, strict=True) for tensor in pair]

    def attach_grads(self) -> th.Tensor:
        """
        Give every parameter a ``.grad`` that is a view of one flat buffer laid out as :attr:`storage` (zeros).

        :return: the flat gradient buffer, written in place by backward passes from then on
        """
        if self.grad_storage is None:
            self.grad_storage = th.zeros_like(self.storage)
            with th.no_grad():
                for param in self.stacked_parameters():
                    param.grad = self.grad_storage.as_strided(param.shape, param.stride(), param.storage_offset())
        return self.grad_storage

    def flat(self) -> th.Tensor:
        """A (K, P) copy of every member's parameters, in SB3's order (weights transposed to SB3's (out, in))."""
        return th.cat([tensor.detach().transpose(1, 2).reshape(self.n_members, -1) for tensor in self.stacked_parameters()], 1)

    def _layers(self, x: th.Tensor, first: int, last: int, activation: nn.Module, after_last: bool) -> th.Tensor:
        in_place = isinstance(activation, nn.Tanh)
        for i in range(first, last):
            x = th.baddbmm(self.biases[i], x, self.weights[i])
            if i < last - 1 or after_last:
                # baddbmm's backward does not read its output, so tanh may overwrite it: one buffer less a layer
                x = x.tanh_() if in_place else activation(x)
        return x

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """
        Q(s, ·) of every member on its own batch.

        :param observations: shape (K, batch, obs_dim)
        :return: shape (K, batch, n_actions)
        """
        if self.head is None:
            return self._layers(observations, 0, len(self.shapes), self.activation, after_last=False)
        head = self.head
        assert self.head_activation is not None
        latent = self._layers(observations, 0, head.trunk_layers, self.activation, after_last=True)
        scores_end = head.trunk_layers + head.stream_layers
        scores = self._layers(latent, head.trunk_layers, scores_end, self.head_activation, after_last=False)
        if not head.dueling:
            return scores
        value = self._layers(latent, scores_end, scores_end + head.stream_layers, self.head_activation, after_last=False)
        return value + scores - scores.mean(dim=2, keepdim=True)

    def load_member(self, k: int, q_net: QNetwork) -> None:
        """
        Copy an SB3 ``QNetwork``'s weights into member k.

        :param k: the member
        :param q_net: a network of the same architecture
        """
        linears = member_linears(q_net)
        if [(linear.in_features, linear.out_features) for linear in linears] != self.shapes:
            raise ValueError(f"the network's layers {linears} do not match the fleet's {self.shapes}")
        with th.no_grad():
            for weight, bias, linear in zip(self.weights, self.biases, linears, strict=True):
                weight[k].copy_(linear.weight.T)
                bias[k, 0].copy_(linear.bias)

    def store_member(self, k: int, q_net: QNetwork) -> None:
        """
        Copy member k's weights into an SB3 ``QNetwork`` of the same architecture.

        :param k: the member
        :param q_net: the destination
        """
        linears = member_linears(q_net)
        with th.no_grad():
            for weight, bias, linear in zip(self.weights, self.biases, linears, strict=True):
                linear.weight.copy_(weight[k].T)
                linear.bias.copy_(bias[k, 0])

    @th.no_grad()
    def copy_from(self, other: "StackedQNetwork", tau: float = 1.0) -> None:
        """
        Polyak update towards ``other`` as SB3's ``polyak_update`` (tau = 1 copies).

        :param other: the source network
        :param tau: the step size
        """
        if tau == 1.0:
            self.storage.copy_(other.storage)
        else:
            self.storage.mul_(1 - tau).add_(other.storage, alpha=tau)
