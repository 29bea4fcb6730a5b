"""
K independent Adams over a fleet's stacked (K, ...) parameters.

Adam is elementwise, so one Adam over the stacked tensors is exactly K independent Adams. Given the network's
flat, padded parameter buffer (:attr:`~sb3_dbrm.fleet.networks.StackedQNetwork.storage`), the step runs once
over that buffer: every element takes the kernel's vector path, so a member's update does not depend on where
it sits in the fleet, nor on the fleet's size (over separate tensors, the last few elements of each tensor,
the members past the last multiple of the vector width, take a scalar path that rounds differently).
"""

from collections.abc import Sequence

import torch as th

# elements per cache line and multiple of every vector width of float32 (AVX-512: 16): the flat buffers' parameters
# start on multiples of it (sb3_dbrm.fleet.networks)
ALIGNMENT = 16
# the fused kernel's four lists: parameters, gradients, first and second moments
_Lists = tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor], list[th.Tensor]]


class StackedAdam:
    """
    K independent Adams (PyTorch's update rule, no weight decay, no AMSGrad) over stacked (K, ...) parameters.

    Over the flat buffers (``storage``), the step is the implementation the SB3 class's optimizer runs, so that a
    member's numbers are its SB3 class's bit for bit: PyTorch's fused Adam kernel (``fused=True``, what DBRM's policy
    asks for), or the sequence of elementwise operations of ``torch.optim.Adam``'s default CPU implementation
    (``_single_tensor_adam``, what SB3's DQN gets), once per distinct learning rate (see :meth:`_fused_groups`).
    All members step together, so the step count (and the bias corrections) is shared.

    :param params: the stacked parameters
    :param learning_rates: one learning rate per member
    :param betas: Adam's β1, β2
    :param eps: Adam's ε
    :param storage: the flat buffer of which every parameter is a view (``None``: the parameters are separate
        tensors, stepped one by one as ``torch.optim.Adam`` steps them)
    :param grad_storage: with ``storage``, the flat buffer of which every parameter's ``.grad`` is a view
    :param fused: with ``storage``, step with the fused kernel (else with ``torch.optim.Adam``'s default CPU
        implementation)
    """

    def __init__(
        self,
        params: list[th.Tensor],
        learning_rates: Sequence[float],
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        storage: th.Tensor | None = None,
        grad_storage: th.Tensor | None = None,
        fused: bool = True,
    ) -> None:
        if (storage is None) != (grad_storage is None):
            raise ValueError("give both the parameters' flat buffer and their gradients' flat buffer, or neither")
        self.params = list(params)
        self.betas = betas
        self.eps = eps
        self.step_count = 0
        device = self.params[0].device
        self.lr = th.tensor(list(learning_rates), device=device)
        self.shared_lr = float(learning_rates[0]) if len(set(learning_rates)) == 1 else None
        self.storage, self.grad_storage = storage, grad_storage
        self.fused = fused
        self.torch_adam: th.optim.Adam | None = None
        self._fused_state: tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor]] | None = None
        if storage is not None:
            for param in self.params:
                if param.untyped_storage().data_ptr() != storage.untyped_storage().data_ptr():
                    raise ValueError("every parameter must be a view of `storage`")
            # the moments laid out as the parameters, and Adam's step as torch's fused Adam keeps it
            self._flat = (th.zeros_like(storage), th.zeros_like(storage), th.zeros((), device=device))
            self.exp_avgs = [self._view(self._flat[0], param) for param in self.params]
            self.exp_avg_sqs = [self._view(self._flat[1], param) for param in self.params]
            self._groups = self._fused_groups(learning_rates)
            return
        if self.shared_lr is not None:
            self.torch_adam = th.optim.Adam(self.params, lr=self.shared_lr, betas=betas, eps=eps, fused=True)
        self.exp_avgs = [th.zeros_like(param) for param in self.params]
        self.exp_avg_sqs = [th.zeros_like(param) for param in self.params]

    @staticmethod
    def _view(flat: th.Tensor, param: th.Tensor) -> th.Tensor:
        """The part of a buffer laid out as the parameters' storage that belongs to ``param``."""
        return flat.as_strided(param.shape, param.stride(), param.storage_offset())

    def _fused_groups(self, learning_rates: Sequence[float]) -> list[tuple[float, _Lists]]:
        """
        The tensors of each call of the fused kernel: the parameters, gradients and moments, as lists of views of
        the flat buffers, one call per distinct learning rate.

        The kernel steps each tensor of its list on the CPU's vectors, and the last ``numel % vector width``
        elements of a tensor one by one, which rounds differently. So that a member steps exactly as its SB3 class's
        Adam steps that member's parameters, each of them one tensor, a member's part of a parameter whose size is not
        a multiple of :data:`ALIGNMENT` (the output bias, of n_actions entries) is a tensor of
        its own. A parameter whose size is one is stored, all members together, as one tensor (its padding included,
        zeros that stay zero), where the learning rate is shared; with a learning rate per member, each member's
        part of every parameter is its own tensor, in the call of its rate.
        """
        assert self.storage is not None and self.grad_storage is not None
        buffers = (self.storage, self.grad_storage, self._flat[0], self._flat[1])
        by_rate: dict[float, list[int]] = {}
        for k, lr in enumerate(learning_rates):
            by_rate.setdefault(float(lr), []).append(k)
        shared = len(by_rate) == 1
        groups = []
        for lr, members in by_rate.items():
            regions: list[tuple[int, int]] = []  # (start, end) in the flat buffers
            for param in self.params:
                start, size = int(param.storage_offset()), int(param[0].numel())
                if shared and size % ALIGNMENT == 0:
                    padded = -(-int(param.numel()) // ALIGNMENT) * ALIGNMENT
                    regions.append((start, start + padded))
                else:
                    regions.extend((start + k * size, start + (k + 1) * size) for k in members)
            merged: list[tuple[int, int]] = []
            for begin, end in sorted(regions):
                if (
                    merged
                    and merged[-1][1] == begin
                    and (end - begin) % ALIGNMENT == 0
                    and not (merged[-1][1] - merged[-1][0]) % ALIGNMENT
                ):
                    merged[-1] = (merged[-1][0], end)
                else:
                    merged.append((begin, end))
            params, grads, exp_avgs, exp_avg_sqs = ([buffer[begin:end] for begin, end in merged] for buffer in buffers)
            groups.append((lr, (params, grads, exp_avgs, exp_avg_sqs)))
        return groups

    @th.no_grad()
    def step(self) -> None:
        """One Adam step of every member, from the parameters' gradients."""
        self.step_count += 1
        if self.storage is not None:
            assert self.grad_storage is not None
            steps = self._flat[2]
            steps.add_(1)
            for lr, tensors in self._groups:
                if self.fused:
                    self._fused(*tensors, [steps] * len(tensors[0]), lr, count=False)
                else:
                    for param, grad, exp_avg, exp_avg_sq in zip(*tensors, strict=True):
                        self._single_tensor(param, grad, exp_avg, exp_avg_sq, lr)
            return
        if self.torch_adam is not None:
            if self._fused_state is None or self.params[0].device.type != "cpu":
                self.torch_adam.step()  # makes the state on its first step
                states = [self.torch_adam.state[param] for param in self.params]
                firsts, seconds, counts = ([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step"))
                self._fused_state = (firsts, seconds, counts)
                return
            grads = [param.grad for param in self.params]
            if any(grad is None for grad in grads):  # torch skips those parameters
                self.torch_adam.step()
                return
            self._fused(self.params, grads, *self._fused_state, self.shared_lr)  # type: ignore[arg-type]
            return
        for param, exp_avg, exp_avg_sq in zip(self.params, self.exp_avgs, self.exp_avg_sqs, strict=True):
            assert param.grad is not None
            self._written_out(param, param.grad, exp_avg, exp_avg_sq, self.lr.view(-1, *([1] * (param.dim() - 1))))

    def _fused(
        self,
        params: list[th.Tensor],
        grads: list[th.Tensor],
        exp_avgs: list[th.Tensor],
        exp_avg_sqs: list[th.Tensor],
        steps: list[th.Tensor],
        lr: float,
        count: bool = True,
    ) -> None:
        """
        What ``torch.optim.Adam(fused=True).step()`` does (``torch.optim.adam._fused_adam``), called directly.

        :param count: add one to the step counts first (``False``: the caller did, e.g. where one count is listed
            for several tensors)
        """
        beta1, beta2 = self.betas
        if count:
            th._foreach_add_(steps, 1)
        th._fused_adam_(
            params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=self.eps,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )

    def _single_tensor(self, param: th.Tensor, grad: th.Tensor, exp_avg: th.Tensor, exp_avg_sq: th.Tensor, lr: float) -> None:
        """``torch.optim.adam._single_tensor_adam``'s operations on one tensor (no weight decay, AMSGrad, capturable)."""
        beta1, beta2 = self.betas
        step = float(self.step_count)
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        bias_correction1 = 1 - beta1**step
        bias_correction2 = 1 - beta2**step
        step_size = lr / bias_correction1
        bias_correction2_sqrt = bias_correction2**0.5
        denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
        param.addcdiv_(exp_avg, denom, value=-step_size)

    def _written_out(
        self, param: th.Tensor, grad: th.Tensor, exp_avg: th.Tensor, exp_avg_sq: th.Tensor, lr: th.Tensor
    ) -> None:
        """Adam's update with a learning rate per element (``lr`` broadcast against ``param``)."""
        beta1, beta2 = self.betas
        bias_correction1 = 1 - beta1**self.step_count
        bias_correction2_sqrt = (1 - beta2**self.step_count) ** 0.5
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        denom = (exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
        param.addcdiv_(exp_avg * (lr / -bias_correction1), denom)

    def moments(self, i: int) -> tuple[th.Tensor, th.Tensor]:
        """The first and second moments of parameter ``i`` (zeros before the first step)."""
        if self.torch_adam is not None:
            state = self.torch_adam.state.get(self.params[i])
            if state:
                return state["exp_avg"], state["exp_avg_sq"]
        return self.exp_avgs[i], self.exp_avg_sqs[i]

    def state_dict(self) -> dict:
        """The optimizer's state: each parameter's moments and the step count."""
        moments = [self.moments(i) for i in range(len(self.params))]
        return {
            "exp_avgs": [first for first, _ in moments],
            "exp_avg_sqs": [second for _, second in moments],
            "step": self.step_count,
        }

    def load_state_dict(self, state: dict) -> None:
        """
        Restore a state from :meth:`state_dict` (or from a checkpoint written before the moments were kept flat).

        :param state: the state
        """
        exp_avgs, exp_avg_sqs = state["exp_avgs"], state["exp_avg_sqs"]
        saved_adam = state.get("torch_adam")
        if saved_adam is not None and saved_adam["state"]:  # torch's Adam kept them, in parameter order
            exp_avgs = [saved_adam["state"][i]["exp_avg"] for i in range(len(self.params))]
            exp_avg_sqs = [saved_adam["state"][i]["exp_avg_sq"] for i in range(len(self.params))]
        self.step_count = int(state["step"])
        if self.storage is None and self.torch_adam is not None:
            # a fresh torch Adam, whose state the next step makes: then the saved moments copied into it
            self.torch_adam.state.clear()
            self._fused_state = None
            if self.step_count > 0:
                for param, first, second in zip(self.params, exp_avgs, exp_avg_sqs, strict=True):
                    self.torch_adam.state[param] = {
                        "step": th.tensor(float(self.step_count), device=param.device),
                        "exp_avg": first.to(param.device).clone(memory_format=th.contiguous_format),
                        "exp_avg_sq": second.to(param.device).clone(memory_format=th.contiguous_format),
                    }
            return
        for tensor, saved in zip(self.exp_avgs + self.exp_avg_sqs, list(exp_avgs) + list(exp_avg_sqs), strict=True):
            tensor.copy_(saved)
        if self.storage is not None:
            self._flat[2].fill_(float(self.step_count))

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
    # each norm reduced in memory order, as torch's clip_grad_norm_ reduces a member's own contiguous tensors: a weight
    # (K, in, out) is laid out as (K, out, in) (a transposed view), and the (K, n_tensors) norms contiguous per member
    per_tensor = th.stack([th.linalg.vector_norm(_memory_order(grad), dim=tuple(range(1, grad.dim()))) for grad in grads], 1)
    norms = th.linalg.vector_norm(per_tensor, dim=1)
    coef = (max_norm / (norms + 1e-6)).clamp_(max=1.0)
    if coef.device.type == "cpu" and bool((coef == 1.0).all()):
        return norms  # multiplying by 1 changes nothing: skip a pass over every gradient
    for grad in grads:
        grad.mul_(coef.view(-1, *([1] * (grad.dim() - 1))))
    return norms


def _memory_order(tensor: th.Tensor) -> th.Tensor:
    """The tensor, or its transpose of the last two dimensions where that one is contiguous (the same elements)."""
    if tensor.dim() == 3 and not tensor.is_contiguous() and tensor.transpose(1, 2).is_contiguous():
        return tensor.transpose(1, 2)
    return tensor
