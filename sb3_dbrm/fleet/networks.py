"""
K MLP Q-networks as one set of stacked tensors, and K independent Adams over them.

Idiom: fastpbrl's vectorized linear layer. Member k's layer l is ``W[l][k]`` of shape (in, out), a view
into one leaf tensor of shape (K, P) (P parameters per member), so that a forward pass is one batched
matrix product per layer, the gradient of every member lands in one (K, P) tensor, and Adam, the
per-member gradient norms and the clipping are a handful of operations on it, whatever the depth.
"""

from collections.abc import Sequence

import torch as th
from stable_baselines3.dqn.policies import QNetwork
from torch import nn


class StackedQNetwork(nn.Module):
    """
    K Q-networks of one architecture (SB3's ``QNetwork`` MLP: linear layers with an activation between them).

    :param n_members: K
    :param layer_sizes: input size, hidden sizes, output size (number of actions)
    :param activation_fn: the activation between layers (an elementwise ``nn.Module`` class, e.g. ``nn.Tanh``)
    :param device: where the parameters live
    """

    def __init__(
        self, n_members: int, layer_sizes: Sequence[int], activation_fn: type[nn.Module], device: th.device | str = "cpu"
    ) -> None:
        super().__init__()
        self.n_members = n_members
        self.layer_sizes = list(layer_sizes)
        self.shapes = list(zip(self.layer_sizes[:-1], self.layer_sizes[1:], strict=True))
        # per member: W1 (in, out), b1 (out,), W2, b2, ...
        self.sizes = [size for n_in, n_out in self.shapes for size in (n_in * n_out, n_out)]
        self.flat = nn.Parameter(th.zeros(n_members, sum(self.sizes), device=device))
        self.activation = activation_fn()

    def layers(self, flat: th.Tensor | None = None) -> list[tuple[th.Tensor, th.Tensor]]:
        """
        The (weight, bias) views of each layer: weights (K, in, out), biases (K, 1, out).

        :param flat: the (K, P) parameters to view (default: this network's)
        :return: one pair per layer
        """
        flat = self.flat if flat is None else flat
        chunks = flat.split(self.sizes, dim=1)
        k = flat.shape[0]
        return [
            (chunks[2 * i].view(k, n_in, n_out), chunks[2 * i + 1].view(k, 1, n_out))
            for i, (n_in, n_out) in enumerate(self.shapes)
        ]

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """
        Q(s, ·) of every member on its own batch.

        :param observations: shape (K, batch, obs_dim)
        :return: shape (K, batch, n_actions)
        """
        x = observations
        layers = self.layers()
        for i, (weight, bias) in enumerate(layers):
            x = th.baddbmm(bias, x, weight)
            if i < len(layers) - 1:
                x = self.activation(x)
        return x

    def load_member(self, k: int, q_net: QNetwork) -> None:
        """
        Copy an SB3 ``QNetwork``'s weights into member k.

        :param k: the member
        :param q_net: a network of the same architecture
        """
        linears = [module for module in q_net.q_net if isinstance(module, nn.Linear)]
        if [(linear.in_features, linear.out_features) for linear in linears] != self.shapes:
            raise ValueError(f"the network's layers {linears} do not match the fleet's {self.shapes}")
        with th.no_grad():
            for (weight, bias), linear in zip(self.layers(), linears, strict=True):
                weight[k].copy_(linear.weight.T)
                bias[k, 0].copy_(linear.bias)

    def store_member(self, k: int, q_net: QNetwork) -> None:
        """
        Copy member k's weights into an SB3 ``QNetwork`` of the same architecture.

        :param k: the member
        :param q_net: the destination
        """
        linears = [module for module in q_net.q_net if isinstance(module, nn.Linear)]
        with th.no_grad():
            for (weight, bias), linear in zip(self.layers(), linears, strict=True):
                linear.weight.copy_(weight[k].T)
                linear.bias.copy_(bias[k, 0])


class StackedAdam:
    """
    K independent Adams (PyTorch's update rule, no weight decay, no AMSGrad) over (K, P) parameters.

    Adam is elementwise, so one update of the stacked tensor is exactly K separate updates; each member has
    its own learning rate (shape (K, 1)). All members take their steps together, so the step count (and with
    it the bias corrections) is shared.

    :param params: the (K, P) leaf tensor
    :param learning_rates: one learning rate per member
    :param betas: Adam's β1, β2
    :param eps: Adam's ε
    """

    def __init__(
        self, params: th.Tensor, learning_rates: Sequence[float], betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        self.params = params
        self.betas = betas
        self.eps = eps
        self.lr = th.tensor(list(learning_rates), dtype=params.dtype, device=params.device).reshape(-1, 1)
        # one shared learning rate: torch's own expression, operation for operation
        self.shared_lr = float(learning_rates[0]) if len(set(learning_rates)) == 1 else None
        self.exp_avg = th.zeros_like(params)
        self.exp_avg_sq = th.zeros_like(params)
        self.step_count = 0

    @th.no_grad()
    def step(self) -> None:
        """One Adam step of every member, from ``params.grad``."""
        grad = self.params.grad
        assert grad is not None
        beta1, beta2 = self.betas
        self.step_count += 1
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1**self.step_count
        bias_correction2_sqrt = (1 - beta2**self.step_count) ** 0.5
        denom = (self.exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
        if self.shared_lr is not None:
            self.params.addcdiv_(self.exp_avg, denom, value=-self.shared_lr / bias_correction1)
        else:
            self.params.addcdiv_(self.exp_avg * (self.lr / -bias_correction1), denom)

    def state_dict(self) -> dict:
        """The optimizer's state (moments and step count)."""
        return {"exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq, "step": self.step_count}

    def load_state_dict(self, state: dict) -> None:
        """
        Restore a state from :meth:`state_dict`.

        :param state: the state
        """
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.step_count = int(state["step"])

    def member_state(self, k: int, flat_to_params: "StackedQNetwork") -> list[dict[str, th.Tensor]]:
        """
        Member k's Adam state per SB3 parameter (in ``q_net.parameters()`` order), for a torch Adam.

        :param k: the member
        :param flat_to_params: the network whose layout the moments share
        :return: one ``{"step", "exp_avg", "exp_avg_sq"}`` per parameter
        """
        states = []
        for (avg_w, avg_b), (sq_w, sq_b) in zip(
            flat_to_params.layers(self.exp_avg), flat_to_params.layers(self.exp_avg_sq), strict=True
        ):
            step = th.tensor(float(self.step_count))
            states.append({"step": step.clone(), "exp_avg": avg_w[k].T.clone(), "exp_avg_sq": sq_w[k].T.clone()})
            states.append({"step": step.clone(), "exp_avg": avg_b[k, 0].clone(), "exp_avg_sq": sq_b[k, 0].clone()})
        return states


def clip_member_grad_norms(grad: th.Tensor, max_norm: float) -> th.Tensor:
    """
    Scale each member's gradient (a row of ``grad``) as ``clip_grad_norm_`` does with that member's own norm.

    ``coef = min(1, max_norm / (‖g_k‖ + 1e-6))``, ‖g_k‖ the 2-norm of all of member k's gradients.

    :param grad: (K, P) gradients, modified in place
    :param max_norm: the maximum norm
    :return: the norms before clipping, shape (K,)
    """
    norms = th.linalg.vector_norm(grad, dim=1)
    grad.mul_((max_norm / (norms + 1e-6)).clamp_(max=1.0).unsqueeze(1))
    return norms
