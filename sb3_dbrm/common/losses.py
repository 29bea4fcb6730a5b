"""The objectives minimized on a batch of Bellman residuals δ, shared by the SB3 classes and the fleet engine."""

import torch as th
from torch.nn import functional as F


def squared_loss(delta: th.Tensor) -> th.Tensor:
    """
    L_D(f; f) = mean δ² over the last dimension (thesis Eq. 2.4 with f' = f).

    :param delta: residuals of shape (..., batch)
    :return: shape (...)
    """
    return delta.square().mean(dim=-1)


def huber_loss(delta: th.Tensor) -> th.Tensor:
    """
    Mean smooth-L1 (Huber, threshold 1) of δ over the last dimension, as ``F.smooth_l1_loss``.

    :param delta: residuals of shape (..., batch)
    :return: shape (...)
    """
    return F.smooth_l1_loss(delta, th.zeros_like(delta), reduction="none").mean(dim=-1)


def power_mean_loss(delta: th.Tensor, p: float | th.Tensor) -> th.Tensor:
    """
    The squared power mean ``(mean |δ|^p)^(2/p)`` over the last dimension: PNormDBRM's objective (thesis Eq. 4.1).

    A monotone transform of ``mean |δ|^p``: same minimizers and update direction, and homogeneous of degree 2
    in δ like ``mean δ²``, so that learning rates and gradient clipping keep their meaning across p. Computed as
    ``m² (mean |δ/m|^p)^(2/p)`` with ``m = max |δ|`` held constant, so that no power overflows float32
    (``|δ|^10`` of residuals of 1e4 does).

    :param delta: residuals of shape (..., batch)
    :param p: the exponent (>= 1), a number or a tensor broadcasting against shape (..., 1)
    :return: shape (...)
    """
    tiny = th.finfo(delta.dtype).tiny
    scale = delta.detach().abs().amax(dim=-1, keepdim=True).clamp_min(tiny)
    power_mean = (delta / scale).abs().pow(p).mean(dim=-1, keepdim=True)
    return (scale.square() * power_mean.clamp_min(tiny).pow(2.0 / p)).squeeze(-1)
