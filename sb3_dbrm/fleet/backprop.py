"""
The gradient of a :class:`~sb3_dbrm.fleet.networks.StackedQNetwork`, computed by hand into buffers made once.

Autograd gives the same numbers, but at the thesis's sizes a fleet update is bound by memory traffic and
per-operation overhead, not arithmetic: autograd allocates every activation and gradient anew (fresh pages the
kernel must zero), records a graph, and runs the activation's backward out of place. Here the forward pass
keeps each layer's activations in buffers allocated once, the backward pass writes each weight's and bias's
gradient straight into its ``.grad`` and runs the activation's backward in place, and the Q-head's gradient
comes from the caller (the loss differentiated in closed form, :func:`squared_loss_and_grad` and
:func:`huber_loss_and_grad`, or by autograd on the small (K, batch) tensor of residuals for the p-norms).
``tests/test_fleet.py`` holds it against autograd.
"""

import torch as th
from torch import nn

from sb3_dbrm.common.losses import huber_loss, squared_loss
from sb3_dbrm.fleet.networks import StackedQNetwork

# activations whose backward can be computed in place from their output
SUPPORTED_ACTIVATIONS = (nn.Tanh, nn.ReLU)


def supports(network: StackedQNetwork) -> bool:
    """Whether :class:`StackedBackprop` can differentiate this network (else the fleet uses autograd)."""
    return network.head is None and type(network.activation) in SUPPORTED_ACTIVATIONS


class StackedBackprop:
    """
    Forward and backward passes of K stacked MLPs without autograd.

    :param network: the network (its parameters receive the gradients)
    :param gradients: whether :meth:`backward` will be called (``False``: forward passes only, e.g. a target network)
    """

    def __init__(self, network: StackedQNetwork, gradients: bool = True) -> None:
        if not supports(network):
            raise ValueError(f"hand-written backprop supports {SUPPORTED_ACTIVATIONS}, not {type(network.activation)}")
        self.network = network
        self.tanh = isinstance(network.activation, nn.Tanh)
        # the parameters as plain lists: a ParameterList's indexing costs more than a small layer's product here
        # (they are updated in place, by Adam and by load_state_dict, never replaced)
        self._weights, self._biases = list(network.weights), list(network.biases)
        self._rows = -1
        self._inputs: th.Tensor | None = None
        self._outputs: list[th.Tensor] = []
        if gradients:
            network.attach_grads()

    def _allocate(self, rows: int, like: th.Tensor) -> None:
        k = self.network.n_members
        self._rows = rows
        self._inputs = th.empty(k, rows, self.network.layer_sizes[0], dtype=like.dtype, device=like.device)
        # the outputs of every layer; the hidden layers' activations overwrite their pre-activations
        self._outputs = [th.empty(k, rows, n_out, dtype=like.dtype, device=like.device) for _, n_out in self.network.shapes]
        # the gradient with respect to each hidden layer's output
        self._grads = [th.empty(k, rows, n_out, dtype=like.dtype, device=like.device) for _, n_out in self.network.shapes[:-1]]

    def inputs(self, rows: int, like: th.Tensor) -> th.Tensor:
        """
        The (K, rows, in) buffer the next :meth:`forward` reads, for the caller to fill in place.

        :param rows: the number of rows per member
        :param like: a tensor of the dtype and device wanted
        :return: the buffer
        """
        if rows != self._rows:
            self._allocate(rows, like)
        assert self._inputs is not None
        return self._inputs

    @th.no_grad()
    def forward(self) -> th.Tensor:
        """
        Q(x, ·) of every member on the rows of :meth:`inputs`, keeping the activations for :meth:`backward`.

        :return: (K, rows, n_actions), a buffer overwritten by the next call
        """
        x = self._inputs
        assert x is not None
        net = self.network
        last = len(net.shapes) - 1
        for i, (weight, bias) in enumerate(zip(self._weights, self._biases, strict=True)):
            out = th.baddbmm(bias, x, weight, out=self._outputs[i])
            if i < last:
                x = out.tanh_() if self.tanh else out.relu_()
        return self._outputs[-1]

    @th.no_grad()
    def backward(self, grad_output: th.Tensor) -> None:
        """
        Write d loss / d θ of every member into the parameters' ``.grad``, given d loss / d Q.

        :param grad_output: (K, rows, n_actions), the gradient with respect to :meth:`forward`'s output
        """
        net = self.network
        grad = grad_output
        for i in range(len(net.shapes) - 1, -1, -1):
            layer_input = self._inputs if i == 0 else self._outputs[i - 1]
            assert layer_input is not None
            weight, bias = self._weights[i], self._biases[i]
            # d loss / d W as SB3's autograd computes it for F.linear, gᵀ x, straight into the (out, in) layout
            th.bmm(grad.transpose(1, 2), layer_input, out=weight.grad.transpose(1, 2))  # type: ignore[union-attr]
            th.sum(grad, dim=1, keepdim=True, out=bias.grad)
            if i == 0:
                break
            upstream = th.bmm(grad, weight.transpose(1, 2), out=self._grads[i - 1])
            if self.tanh:
                # d tanh = (1 - y²) from the output y, written over the incoming gradient
                th.ops.aten.tanh_backward.grad_input(upstream, layer_input, grad_input=upstream)
            else:
                th.ops.aten.threshold_backward.grad_input(upstream, layer_input, 0.0, grad_input=upstream)
            grad = upstream


def squared_loss_and_grad(delta: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    ``mean δ²`` over the batch and its gradient ``2δ/B``, bit for bit what autograd gives for
    :func:`~sb3_dbrm.common.losses.squared_loss` (the mean's backward scales by 1/B rounded to the
    tensor's float type, the square's multiplies by 2δ), without recording a graph.

    :param delta: residuals (K, B)
    :return: the losses (K,) and d loss / d δ (K, B)
    """
    return squared_loss(delta), (2 * delta) * (1.0 / delta.shape[-1])


def huber_loss_and_grad(delta: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """
    Mean smooth-L1 (threshold 1) over the batch and its gradient ``clamp(δ, -1, 1)/B``, bit for bit what autograd
    gives for :func:`~sb3_dbrm.common.losses.huber_loss`, without recording a graph.

    :param delta: residuals (K, B)
    :return: the losses (K,) and d loss / d δ (K, B)
    """
    return huber_loss(delta), delta.clamp(-1.0, 1.0) * (1.0 / delta.shape[-1])
