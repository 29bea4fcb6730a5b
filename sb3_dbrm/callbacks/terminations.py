"""Count the episodes that end by termination, as opposed to the time limit, during training."""

from stable_baselines3.common.callbacks import BaseCallback


class TerminationCounter(BaseCallback):
    """
    Count training episodes that end by termination rather than by truncation (the time limit).

    On Acrobot-v1 and MountainCar-v0 those are the successes, the only transitions whose target has no
    -1 / (1 - γ) bootstrap to fall back on: an agent whose data holds none cannot learn the goal. (On CartPole
    they are the failures.) The step of each one is kept in :attr:`steps`; ``rollout/terminations`` logs the
    running count (recorded at the end of each rollout, not at every step).

    :param verbose: verbosity level
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.steps: list[int] = []

    @property
    def terminations(self) -> int:
        """Episodes ended by termination so far."""
        return len(self.steps)

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if done and not info.get("TimeLimit.truncated", False):
                self.steps.append(self.num_timesteps)
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("rollout/terminations", self.terminations)
