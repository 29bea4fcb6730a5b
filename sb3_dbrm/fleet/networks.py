"""
K MLP Q-networks as stacked tensors, and K independent Adams over them.

Idiom: fastpbrl's vectorized linear layer. Layer l of every member is one tensor of shape (K, in, out)
(biases (K, 1, out)), so a forward pass is one batched matrix product per layer. Adam is elementwise, so
one Adam over the stacked tensors is exactly K independent Adams; only gradient clipping mixes a
member's entries, and it is computed per member.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import torch as th
from stable_baselines3.dqn.policies import QNetwork
from torch import nn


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
        self.weights = nn.ParameterList(
            [nn.Parameter(th.zeros(n_members, n_in, n_out, device=device)) for n_in, n_out in self.shapes]
        )
        self.biases = nn.ParameterList(
            [nn.Parameter(th.zeros(n_members, 1, n_out, device=device)) for _, n_out in self.shapes]
        )
        self.activation = activation_fn()
        self.head_activation = head.activation_fn() if head is not None else None

    def stacked_parameters(self) -> list[th.Tensor]:
        """The parameters in SB3's ``q_net.parameters()`` order: weight then bias of each layer, each (K, ...)."""
        return [tensor for pair in zip(self.weights, self.biases, strict=True) for tensor in pair]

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
        for target, source in zip(self.stacked_parameters(), other.stacked_parameters(), strict=True):
            if tau == 1.0:
                target.copy_(source)
            else:
                target.mul_(1 - tau).add_(source, alpha=tau)


class StackedAdam:
    """
    K independent Adams (PyTorch's update rule, no weight decay, no AMSGrad) over stacked (K, ...) parameters.

    With one learning rate for all members this is ``torch.optim.Adam`` itself over the stacked tensors
    (fused, the implementation DBRM's policy uses): Adam is elementwise, so it is exactly K separate Adams.
    With a learning rate per member, the same update is written out with the rates broadcast over the
    members. All members step together, so the step count (and the bias corrections) is shared.

    :param params: the stacked parameters
    :param learning_rates: one learning rate per member
    :param betas: Adam's β1, β2
    :param eps: Adam's ε
    """

    def __init__(
        self,
        params: list[th.Tensor],
        learning_rates: Sequence[float],
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        self.betas = betas
        self.eps = eps
        self.torch_adam: th.optim.Adam | None = None
        if len(set(learning_rates)) == 1:
            self.torch_adam = th.optim.Adam(self.params, lr=float(learning_rates[0]), betas=betas, eps=eps, fused=True)
        device = self.params[0].device
        self.lr = th.tensor(list(learning_rates), device=device)
        self.exp_avgs = [th.zeros_like(param) for param in self.params]
        self.exp_avg_sqs = [th.zeros_like(param) for param in self.params]
        self.step_count = 0
        # torch Adam's state tensors (moments, steps), once it has made them: the fused kernel is then called on
        # them directly, without the optimizer's per-step bookkeeping (the same kernel and arguments, the same bits)
        self._fused_state: tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor]] | None = None

    @th.no_grad()
    def step(self) -> None:
        """One Adam step of every member, from the parameters' gradients."""
        self.step_count += 1
        if self.torch_adam is not None:
            if self._fused_state is None or self.params[0].device.type != "cpu":
                self.torch_adam.step()  # makes the state on its first step
                states = [self.torch_adam.state[param] for param in self.params]
                self._fused_state = tuple([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step"))
                return
            self._fused_step(*self._fused_state)
            return
        beta1, beta2 = self.betas
        bias_correction1 = 1 - beta1**self.step_count
        bias_correction2_sqrt = (1 - beta2**self.step_count) ** 0.5
        for param, exp_avg, exp_avg_sq in zip(self.params, self.exp_avgs, self.exp_avg_sqs, strict=True):
            grad = param.grad
            assert grad is not None
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
            step_size = (self.lr / -bias_correction1).view(-1, *([1] * (param.dim() - 1)))
            param.addcdiv_(exp_avg * step_size, denom)

    def _fused_step(self, exp_avgs: list[th.Tensor], exp_avg_sqs: list[th.Tensor], steps: list[th.Tensor]) -> None:
        """What ``torch.optim.Adam(fused=True).step()`` does on the CPU (``torch.optim.adam._fused_adam``), called directly."""
        assert self.torch_adam is not None
        group = self.torch_adam.param_groups[0]
        grads = [param.grad for param in self.params]
        if any(grad is None for grad in grads):  # torch skips those parameters
            self.torch_adam.step()
            return
        beta1, beta2 = group["betas"]
        th._foreach_add_(steps, 1)
        th._fused_adam_(
            self.params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=group["eps"],
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )

    def moments(self, i: int) -> tuple[th.Tensor, th.Tensor]:
        """The first and second moments of parameter ``i`` (zeros before the first step)."""
        if self.torch_adam is not None:
            state = self.torch_adam.state.get(self.params[i])
            if not state:
                return self.exp_avgs[i], self.exp_avg_sqs[i]
            return state["exp_avg"], state["exp_avg_sq"]
        return self.exp_avgs[i], self.exp_avg_sqs[i]

    def state_dict(self) -> dict:
        """The optimizer's state (moments and step count)."""
        return {
            "torch_adam": None if self.torch_adam is None else self.torch_adam.state_dict(),
            "exp_avgs": self.exp_avgs,
            "exp_avg_sqs": self.exp_avg_sqs,
            "step": self.step_count,
        }

    def load_state_dict(self, state: dict) -> None:
        """
        Restore a state from :meth:`state_dict`.

        :param state: the state
        """
        if self.torch_adam is not None:
            self.torch_adam.load_state_dict(state["torch_adam"])
            self._fused_state = None  # new state tensors
        for tensor, saved in zip(self.exp_avgs + self.exp_avg_sqs, state["exp_avgs"] + state["exp_avg_sqs"], strict=True):
            tensor.copy_(saved)
        self.step_count = int(state["step"])

    def member_state(self, k: int) -> list[dict[str, th.Tensor]]:
        """
        Member k's Adam state per SB3 parameter (``q_net.parameters()`` order, SB3's shapes), for a torch Adam.

        :param k: the member
        :return: one ``{"step", "exp_avg", "exp_avg_sq"}`` per parameter
        """
        states = []
        for i, param in enumerate(self.params):
            exp_avg, exp_avg_sq = self.moments(i)
            # weights are stored (in, out), SB3's are (out, in); biases (1, out), SB3's (out,)
            to_sb3 = (lambda t: t[k].T) if i % 2 == 0 else (lambda t: t[k, 0])
            assert param.dim() == 3
            states.append(
                {
                    "step": th.tensor(float(self.step_count)),
                    # contiguous, as torch's Adam makes its own state: its fused kernel walks the moments in the
                    # parameter's memory order, so a transposed copy would pair each weight with another's moments
                    "exp_avg": to_sb3(exp_avg).clone(memory_format=th.contiguous_format),
                    "exp_avg_sq": to_sb3(exp_avg_sq).clone(memory_format=th.contiguous_format),
                }
            )
        return states


def clip_member_grad_norms(grads: list[th.Tensor], max_norm: float) -> th.Tensor:
    """
    Scale each member's gradients as ``clip_grad_norm_`` does, with that member's own norm.

    ``coef = min(1, max_norm / (‖g_k‖ + 1e-6))``, ‖g_k‖ the 2-norm of the per-tensor norms of member k's gradients.

    :param grads: stacked (K, ...) gradients, modified in place
    :param max_norm: the maximum norm
    :return: the norms before clipping, shape (K,)
    """
    per_tensor = th.stack([th.linalg.vector_norm(grad, dim=tuple(range(1, grad.dim()))) for grad in grads])
    norms = th.linalg.vector_norm(per_tensor, dim=0)
    coef = (max_norm / (norms + 1e-6)).clamp_(max=1.0)
    if coef.device.type == "cpu" and bool((coef == 1.0).all()):
        return norms  # multiplying by 1 changes nothing: skip a pass over every gradient
    for grad in grads:
        grad.mul_(coef.view(-1, *([1] * (grad.dim() - 1))))
    return norms
