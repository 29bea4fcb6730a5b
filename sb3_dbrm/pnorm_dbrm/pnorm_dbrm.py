import math
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_dbrm.common import checks
from sb3_dbrm.common.losses import power_mean_loss
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.dbrm.dbrm import DBRM
from sb3_dbrm.dbrm.policies import DBRMPolicy

SelfPNormDBRM = TypeVar("SelfPNormDBRM", bound="PNormDBRM")


class PNormDBRM(DBRM):
    """
    DBRM with a p-norm objective, ``mean |δ|^p`` (thesis Eq. 4.1), to resist distribution mismatch.

    Larger p weighs the worst-fitted transitions more (p → ∞ is the ℓ∞ norm of the residuals).
    The loss actually minimized is the squared power mean ``(mean |δ|^p)^(2/p)``, a monotone
    transform of Eq. 4.1: same minimizers, same update direction on every batch, and exactly
    DBRM's ``mean δ²`` at p = 2. It is computed as ``m² (mean |δ/m|^p)^(2/p)`` with ``m = max |δ|``
    held constant, so that no power overflows: with p = 10 and residuals of 1e4, ``mean |δ|^p``
    (1e40) is not representable in float32, while this loss (about 1e8) and its gradient are.
    Because the transform is homogeneous of degree 2 in δ, the gradient scale matches DBRM's, and
    ``max_grad_norm`` and the learning rate keep their meaning across p.

    Takes DBRM's parameters (see :class:`sb3_dbrm.DBRM`) except ``loss``, plus ``p``. Its defaults stay the thesis's
    settings (64-64 tanh, no Q-head, ε 0.1 → 0.02 over the whole run, batch 32): by the defaults study's rule 5
    (``docs/defaults.md``, stage 2b) it does not take DBRM's: at them it learned Acrobot-v1 on 19 of 20 seeds (0 of 20
    at its own), but its CartPole-v1 IQM fell by more than the rule's margin (360.8 against 396.8). On Acrobot, pass
    ``**sb3_dbrm.common.thesis.DEFAULTS_STUDY_HYPERPARAMS``.

    :param p: the norm's exponent, a finite float ``>= 1`` (the thesis tried 6 and 10)
    """

    # the thesis's network when ``policy_kwargs`` is None (DBRM's default network is not PNormDBRM's: see above)
    default_policy_kwargs: ClassVar[dict[str, Any]] = THESIS_HYPERPARAMS["policy_kwargs"]

    def __init__(
        self,
        policy: str | type[DBRMPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 50_000,
        learning_starts: int = 1_000,
        batch_size: int = 32,
        tau: float | None = None,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int | None = None,
        exploration_fraction: float = 1.0,
        exploration_initial_eps: float = 0.1,
        exploration_final_eps: float = 0.02,
        max_grad_norm: float = 10,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        residual_weight: float = 1.0,
        p: float = 10.0,
        _init_setup_model: bool = True,
    ) -> None:
        self.p = checks.real("p", p, 1.0, math.inf, high_open=True)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            loss="squared",
            residual_weight=residual_weight,
            _init_setup_model=_init_setup_model,
        )

    def _residual_loss(self, delta: th.Tensor) -> th.Tensor:
        if self.p == 2.0:
            return super()._residual_loss(delta)
        return power_mean_loss(delta.reshape(-1), self.p)

    def learn(
        self: SelfPNormDBRM,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "PNormDBRM",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPNormDBRM:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
