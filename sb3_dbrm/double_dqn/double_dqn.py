from typing import ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import MaybeCallback
from torch.nn import functional as F

from sb3_dbrm.common.heads import QHeadPolicy
from sb3_dbrm.double_dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

SelfDoubleDQN = TypeVar("SelfDoubleDQN", bound="DoubleDQN")


class DoubleDQN(DQN):
    """
    Double DQN (van Hasselt, Guez and Silver 2016)

    Paper: https://arxiv.org/abs/1509.06461

    SB3's DQN with one change in ``train()``: the online network picks the next action and the target network
    values it, ``y = r + γ (1 - done) Q_target(s', argmax_a' Q_online(s', a'))``, in place of
    ``max_a' Q_target(s', a')``; the Huber loss, the gradient clipping, the target updates and the logging are
    DQN's. This is the target of OpenAI Baselines' ``deepq`` (``double_q=True`` by default there).

    The policies (``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``) are DQN's with the Q-head options of
    :class:`~sb3_dbrm.common.heads.QHeadPolicy` (``policy_kwargs=dict(dueling=True)``; off by default).

    Takes the parameters of :class:`stable_baselines3.DQN`, in its order and with its defaults (SB3's, not the
    thesis's: pass ``**sb3_dbrm.common.thesis.THESIS_DQN_HYPERPARAMS`` for those).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: QHeadPolicy

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)

        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad():
                # a* = argmax_a' Q_online(s', a'): the online network chooses ...
                next_actions = self.q_net(replay_data.next_observations).argmax(dim=1, keepdim=True)
                # ... and the target network evaluates: Q_target(s', a*)
                next_q_values = th.gather(self.q_net_target(replay_data.next_observations), dim=1, index=next_actions)
                # y = r + γ (1 - done) Q_target(s', a*)
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values

            # Q_online(s, a) for the actions taken
            current_q_values = th.gather(self.q_net(replay_data.observations), dim=1, index=replay_data.actions.long())

            # Huber loss, as DQN's
            loss = F.smooth_l1_loss(current_q_values, target_q_values)
            losses.append(loss.item())

            self.policy.optimizer.zero_grad()
            loss.backward()
            # Clip gradient norm
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()

        # Increase update counter
        self._n_updates += gradient_steps

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    def learn(
        self: SelfDoubleDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DoubleDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDoubleDQN:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
