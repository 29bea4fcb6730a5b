"""Restore, at the end of training, the policy with the best mean training return (Baselines deepq's checkpoints)."""

import copy
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_dbrm.common.best_checkpoint import CHECKPOINT_FREQ, N_EPISODES, BestTrainingReward


class RestoreBestCheckpoint(BaseCallback):
    """
    OpenAI Baselines ``deepq.learn``'s ``checkpoint_freq``: keep the policy whenever the mean training return of the
    last 100 episodes, checked every ``check_freq`` steps, beats the best so far, and load it back when training ends
    (the rule: :class:`~sb3_dbrm.common.best_checkpoint.BestTrainingReward`).

    For any SB3 off-policy algorithm on one environment (DQN, DoubleDQN, DBRM, PNormDBRM, DSBRM). The episode returns
    are the environment's rewards summed over each episode (terminated or truncated), as deepq sums them. The check
    at step t (``num_timesteps - 1``, deepq's count from 0) is made once the updates that follow the rollout of step
    t are done: with ``train_freq=1``, step t's own update, after which deepq checks. The kept policy is a copy of
    ``model.policy``'s state (its Q-network and, for Q-learning, its target network), which is what is loaded back;
    the optimizer's state is not.

    Put it before an evaluation callback in the list given to ``learn()`` for the last evaluation to see the
    restored policy: callbacks end in the order given.

    :param check_freq: steps between checks (deepq's ``checkpoint_freq``: 10 000)
    :param n_episodes: the episodes the mean is over (deepq's: 100)
    :param verbose: 1 to print each save and the restore
    """

    def __init__(self, check_freq: int = CHECKPOINT_FREQ, n_episodes: int = N_EPISODES, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.check_freq = check_freq
        self.n_episodes = n_episodes
        BestTrainingReward(check_freq, 0, n_episodes)  # checks the arguments now, not when training starts
        self.rule: BestTrainingReward | None = None
        self.best_state: dict[str, Any] | None = None
        self.best_step: int | None = None
        self._episode_return = 0.0
        self._pending: int | None = None

    def _init_callback(self) -> None:
        if self.training_env.num_envs != 1:
            raise ValueError(f"RestoreBestCheckpoint follows one environment's episodes, not {self.training_env.num_envs}")

    def _on_training_start(self) -> None:
        self.rule = BestTrainingReward(self.check_freq, int(self.model.learning_starts), self.n_episodes)  # type: ignore[attr-defined]
        self.best_state, self.best_step = None, None
        self._episode_return, self._pending = 0.0, None

    def _on_rollout_start(self) -> None:
        self._check_pending()  # the updates after the last rollout are done

    def _on_step(self) -> bool:
        assert self.rule is not None
        self._episode_return += float(self.locals["rewards"][0])
        if self.locals["dones"][0]:
            self.rule.add_episode(self._episode_return)
            self._episode_return = 0.0
        step = self.num_timesteps - 1
        if self.rule.due(step):
            self._pending = step
        return True

    def _on_training_end(self) -> None:
        self._check_pending()
        if self.best_state is None:
            return
        self.model.policy.load_state_dict(self.best_state)
        if self.verbose >= 1:
            assert self.rule is not None
            print(f"Restored the policy of step {self.best_step}, mean training return {self.rule.best}")

    def _check_pending(self) -> None:
        if self._pending is None:
            return
        assert self.rule is not None
        step, self._pending = self._pending, None
        if self.rule.check(step):
            self.best_state = copy.deepcopy(self.model.policy.state_dict())
            self.best_step = step
            if self.verbose >= 1:
                print(f"Saving the policy of step {step}: mean training return {self.rule.best}")
