"""
The fleet's online loop with each member's end-of-run restore of its best checkpoint (:mod:`sb3_dbrm.fleet.best_checkpoint`),
when the fleet was made with ``best_checkpoint_freq``.
"""

from typing import Any

import numpy as np

from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.loops import FleetLoops


class FleetRestore(FleetLoops):
    """The online loop with each member's deepq restore (``best_checkpoint_freq``), when the fleet has one."""

    def _start(self, total: int, evaluation: FleetEvaluation | None) -> None:
        super()._start(total, evaluation)
        if self.best_checkpoints is not None:
            self.best_checkpoints.reset()

    def _online_step(self, total_timesteps: int, evaluation: FleetEvaluation | None, recorder: Any = None) -> None:
        super()._online_step(total_timesteps, evaluation, recorder)
        if self.best_checkpoints is not None:
            ended = self._episode_lengths == 0  # the members whose episode this step ended (and reset)
            returns = [self.logs.episode_returns[member][-1] for member in np.flatnonzero(ended)]
            self.best_checkpoints.observe(self.num_timesteps - 1, ended, returns)

    def _finish(self, evaluation: FleetEvaluation | None, checkpoint_dir: Any, log_interval: int) -> None:
        if self.mode == "online" and self.best_checkpoints is not None:
            self.best_checkpoints.restore()  # before the last evaluation, which then evaluates what learn returns
        super()._finish(evaluation, checkpoint_dir, log_interval)
