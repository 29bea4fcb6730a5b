"""
OpenAI Baselines ``deepq.learn``'s end-of-run restore, as a rule on one agent's training episodes.

``deepq.learn(checkpoint_freq=10000)`` (``baselines/deepq/deepq.py``, lines 309 and 318-330 at commit ``ea25b9e``)
keeps the return of every training episode; at a step ``t`` (counted from 0) with ``t > learning_starts``, more than
100 episodes begun (so at least 100 ended) and ``t % checkpoint_freq == 0``, it rounds the mean return of the last 100
ended episodes to one decimal and saves the model if that mean is higher than the last saved one's (or none was
saved). At the end of ``learn`` it loads the saved model back, if it saved one: ``learn`` returns the model with the
best such mean, not the last one. The check comes after the step's update, so the saved model has learned from it.

:class:`BestTrainingReward` is that rule for one agent; the SB3 callback
(:class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint`) and the fleet (:mod:`sb3_dbrm.fleet.best_checkpoint`) keep
the weights it says to keep.
"""

from collections import deque
from typing import Any

import numpy as np

from sb3_dbrm.common import checks

# deepq.learn's defaults: checkpoint_freq=10000; the mean over the last 100 episodes (episode_rewards[-101:-1])
CHECKPOINT_FREQ = 10_000
N_EPISODES = 100


class BestTrainingReward:
    """
    When deepq's ``learn`` saves its model: at the check steps, when the mean training return of the last
    ``n_episodes`` episodes, rounded to one decimal, beats the best so far.

    :param check_freq: steps between checks (deepq's ``checkpoint_freq``)
    :param learning_starts: no check at a step ``t <= learning_starts`` (deepq's ``learning_starts``)
    :param n_episodes: the episodes the mean is over, and the fewest ended episodes a check needs
    """

    def __init__(self, check_freq: int = CHECKPOINT_FREQ, learning_starts: int = 0, n_episodes: int = N_EPISODES) -> None:
        self.check_freq = checks.integer("check_freq", check_freq, 1)
        self.learning_starts = checks.integer("learning_starts", learning_starts, 0)
        self.n_episodes = checks.integer("n_episodes", n_episodes, 1)
        self.returns: deque[float] = deque(maxlen=self.n_episodes)
        self.episodes = 0
        # the rounded mean of the last save (None: nothing saved yet)
        self.best: float | None = None

    def add_episode(self, episode_return: float) -> None:
        """
        An episode ended (terminated or truncated).

        :param episode_return: its undiscounted return
        """
        self.returns.append(float(episode_return))
        self.episodes += 1

    def due(self, step: int) -> bool:
        """
        Whether ``step`` is a check step: ``step % check_freq == 0``, after ``learning_starts``, with enough episodes.

        :param step: the step just done, counted from 0 (an SB3 model's ``num_timesteps - 1``)
        :return: whether deepq compares the mean return at that step
        """
        return step > self.learning_starts and step % self.check_freq == 0 and self.episodes >= self.n_episodes

    def mean(self) -> float:
        """The mean return of the last ``n_episodes`` episodes, rounded to one decimal as deepq rounds it."""
        # round(np.mean(...), 1) in deepq: NumPy's rounding (half to even on the scaled value), as np.round's
        return float(np.round(np.mean(self.returns), 1))

    def check(self, step: int) -> bool:
        """
        deepq's check at ``step``: whether to save the model now (and, if so, the mean is the new best).

        :param step: the step just done, counted from 0
        :return: ``True`` when ``step`` is a check step and the mean beats the last saved one (or none was saved)
        """
        if not self.due(step):
            return False
        mean = self.mean()
        if self.best is not None and mean <= self.best:
            return False
        self.best = mean
        return True

    def state_dict(self) -> dict[str, Any]:
        """The rule's state (for a checkpoint of the run)."""
        return {"returns": list(self.returns), "episodes": self.episodes, "best": self.best}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """
        Restore the state :meth:`state_dict` gave.

        :param state: the state
        """
        self.returns = deque(state["returns"], maxlen=self.n_episodes)
        self.episodes, self.best = int(state["episodes"]), state["best"]
