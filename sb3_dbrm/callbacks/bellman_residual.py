import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from sb3_dbrm.common.residuals import bellman_residuals, joint_q_values


class BellmanResidualCallback(BaseCallback):
    """
    Log the Bellman residual of any DQN-family model the way DBRM logs its own.

    Every ``log_freq`` calls, samples ``batch_size`` transitions from the model's replay buffer and
    records ``train/bellman_residual`` (mean δ² with the online network on both sides, L_D(f; f) of
    the thesis) and ``train/q_mean`` (mean Q(s, a) of the batch), averaged until the next log dump,
    and ``train/n_updates`` on every step.
    With DQN this gives the curve of the thesis's Fig. 4.1 (bottom row) from the same definition as
    DBRM's, so the two can share a plot.

    :param log_freq: evaluate the residual every ``log_freq`` environment steps (calls of ``env.step``)
    :param batch_size: transitions per estimate; ``None`` uses the model's ``batch_size``
    :param verbose: verbosity level
    """

    def __init__(self, log_freq: int = 10, batch_size: int | None = None, verbose: int = 0):
        super().__init__(verbose)
        if log_freq < 1:
            raise ValueError(f"`log_freq` must be >= 1 (got {log_freq})")
        self.log_freq = log_freq
        self.batch_size = batch_size

    def _init_callback(self) -> None:
        if not isinstance(self.model, DQN):
            raise TypeError(f"BellmanResidualCallback needs a DQN-family model, got {type(self.model).__name__}")

    def _on_step(self) -> bool:
        model = self.model
        assert isinstance(model, DQN) and model.replay_buffer is not None
        # DQN keeps n_updates out of TensorBoard; this puts it on the same axis as DBRM's
        self.logger.record("train/n_updates", model._n_updates)
        if self.n_calls % self.log_freq != 0 or model.num_timesteps < model.learning_starts or model.replay_buffer.size() == 0:
            return True
        replay_data = model.replay_buffer.sample(self.batch_size or model.batch_size, env=model._vec_normalize_env)
        with th.no_grad():
            q_values, next_q_values = joint_q_values(model.q_net, replay_data.observations, replay_data.next_observations)
            q_taken = q_values.gather(1, replay_data.actions.long())
            delta = bellman_residuals(q_taken, next_q_values, replay_data, model.gamma)
        self.logger.record_mean("train/bellman_residual", delta.square().mean().item())
        self.logger.record_mean("train/q_mean", q_taken.mean().item())
        return True
