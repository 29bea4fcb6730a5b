"""
A fleet's run loops: online (``learn``: act, step, store, update, as SB3's ``learn()``) and offline
(``learn_offline``: ``train_offline``'s semantics), with their evaluations, log dumps and checkpoints.
"""

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch as th

from sb3_dbrm.fleet.buffers import FleetReplayBuffer
from sb3_dbrm.fleet.envs import BatchedFleetEnv
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.resume import FleetCheckpoints
from sb3_dbrm.offline.dataset import TransitionDataset

SelfFleet = TypeVar("SelfFleet", bound="FleetLoops")


class FleetLoops(FleetCheckpoints):
    """The online and offline training loops."""

    def _actions(self, observations: np.ndarray) -> np.ndarray:
        """ε-greedy actions of every member (uniform before learning starts), as SB3's ``_sample_action``."""
        coins, random_actions = self.streams.exploration_draws()
        if self.num_timesteps < self.learning_starts:
            return random_actions
        obs = th.as_tensor(observations, device=self.device).unsqueeze(1)
        greedy = self.q_values(obs).argmax(dim=2).squeeze(1).cpu().numpy() + int(self.action_space.start)
        return np.where(coins < self.exploration_rate, random_actions, greedy)

    def _evaluate(self, evaluation: FleetEvaluation) -> None:
        timestep = self.num_timesteps
        results = evaluation.evaluate(self.q_values, timestep, self.seeds, self.noise_levels, self.device)
        eval_scalars = {
            "eval/mc_return": np.array([result.mean for result in results]),
            "eval/mc_return_ci_low": np.array([result.ci_low for result in results]),
            "eval/mc_return_ci_high": np.array([result.ci_high for result in results]),
            "eval/mc_ep_length": np.array([result.lengths.mean() for result in results]),
        }
        self._dump(timestep, eval_scalars)

    def learn(
        self: SelfFleet,
        total_timesteps: int,
        evaluation: FleetEvaluation | None = None,
        tensorboard_log: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        log_interval: int = 1_000,
        checkpoint_dir: str | os.PathLike | None = None,
        checkpoint_interval: int | None = None,
        progress_bar: bool = False,
        recorder: Callable[..., None] | None = None,
    ) -> SelfFleet:
        """
        Train every member for ``total_timesteps`` environment steps, as SB3's ``learn()`` trains each.

        Per step, in SB3's order: ε-greedy actions, one batched env step, the evaluation if due (before the
        transition is stored, as a callback's ``on_step``), the transitions stored (never one that crosses an
        episode boundary: ended members are reset after), the exploration rate and DQN's target network updated,
        then, every ``train_freq`` steps after ``learning_starts``, ``gradient_steps`` updates.

        :param total_timesteps: environment steps of each member
        :param evaluation: the thesis's evaluation protocol (:class:`FleetEvaluation`), or ``None``
        :param tensorboard_log: folder of the members' TensorBoard folders (one per member name), a list of one
            folder per member, or ``None``
        :param log_interval: steps between log dumps (each evaluation dumps too)
        :param checkpoint_dir: folder of the checkpoint: a fleet started with a checkpoint there resumes from it
        :param checkpoint_interval: steps between checkpoints (default: 10 a run)
        :param progress_bar: show a progress bar
        :param recorder: called at every step, after the members stored their transitions and before that step's
            checkpoint, with the step's index (from 0; a resumed run goes on from its checkpoint's) and the K
            transitions: ``recorder(step, observations, actions, rewards, next_observations, terminated, truncated)``,
            arrays of shape (K, ...), ``next_observations`` the true last ones at an episode's end.
            :mod:`sb3_dbrm.fleet.collect` records datasets with it; it must not change the arrays
        :return: the fleet
        """
        self._check_run_args(total_timesteps, log_interval, checkpoint_dir, checkpoint_interval)
        self.mode = "online"
        if self.buffer is None:
            obs_dim = self.obs_dim
            self.buffer = FleetReplayBuffer(
                self.n_members, self.buffer_size, obs_dim, self.device, self.handle_timeout_termination, self.double_sample
            )
        resumed = self._try_resume(checkpoint_dir, "online", total_timesteps, evaluation)
        if not resumed:
            self._start(total_timesteps, evaluation)
            self._observations = self.env.reset()
            self._episode_returns = np.zeros(self.n_members)
            self._episode_lengths = np.zeros(self.n_members, dtype=np.int64)
        self._open_run(tensorboard_log, evaluation, resumed)
        interval = checkpoint_interval or max(1, total_timesteps // 10)
        bar = self._progress(progress_bar, total_timesteps)
        try:
            while self.num_timesteps < total_timesteps:
                self._online_step(total_timesteps, evaluation, recorder)
                self._after_step(log_interval, checkpoint_dir, interval, bar)
            self._finish(evaluation, checkpoint_dir, log_interval)
        finally:
            self._close_run(bar)
        return self

    def _online_step(
        self, total_timesteps: int, evaluation: FleetEvaluation | None, recorder: Callable[..., None] | None = None
    ) -> None:
        assert self.buffer is not None
        observations = self._observations
        actions = self._actions(observations)
        second: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self._second_noise is not None:
            assert isinstance(self.env, BatchedFleetEnv)
            # DSBRM's s'' ~ P(s, a): from the state before the step and the commanded action, with its own noise
            # draw, before the env steps (as DoubleSampleWrapper draws it from a snapshot)
            second_observations, second_rewards, second_terminated = self.env.sample_next(actions, self._second_noise)
            second = (second_observations, second_rewards, second_terminated)
        next_observations, rewards, terminated, truncated = self.env.step(actions)
        self.num_timesteps += 1
        self._episode_returns += rewards
        self._episode_lengths += 1
        if evaluation is not None and evaluation.due(self.num_timesteps):
            self._evaluate(evaluation)
        self.buffer.add(observations, next_observations, actions, rewards, terminated, truncated, second)
        if recorder is not None:
            recorder(self.num_timesteps - 1, observations, actions, rewards, next_observations, terminated, truncated)
        ended = terminated | truncated
        if ended.any():
            for member in np.flatnonzero(ended):
                self.logs.episode_returns[member].append(float(self._episode_returns[member]))
                self.logs.episode_lengths[member].append(int(self._episode_lengths[member]))
                if terminated[member]:
                    self.terminations[member].append(self.num_timesteps)
            self._episode_returns[ended] = 0.0
            self._episode_lengths[ended] = 0
            next_observations = self.env.reset(ended)
        self._observations = next_observations
        # SB3's _on_step: DQN's target network, then the exploration rate at the new progress
        self._n_calls += 1
        if self.q_target is not None and self._n_calls % max(self.target_update_interval or 1, 1) == 0:
            self._sync_target()
        self.exploration_rate = self.exploration_schedule(1.0 - self.num_timesteps / total_timesteps)
        if self.num_timesteps % self.train_freq == 0 and self.num_timesteps > self.learning_starts:
            for _ in range(self.gradient_steps):
                self.update(self.buffer.sample(self.streams.indices(self.buffer.size())))

    def learn_offline(
        self: SelfFleet,
        datasets: TransitionDataset | str | os.PathLike | Sequence[TransitionDataset | str | os.PathLike],
        gradient_steps: int,
        evaluation: FleetEvaluation | None = None,
        tensorboard_log: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        log_interval: int = 1_000,
        checkpoint_dir: str | os.PathLike | None = None,
        checkpoint_interval: int | None = None,
        progress_bar: bool = False,
    ) -> SelfFleet:
        """
        Train every member on a fixed dataset, never stepping an environment: ``train_offline``'s semantics.

        Each iteration is one gradient step of every member on a minibatch of its own dataset; a "timestep" is
        a gradient step (evaluations and logs count them); DQN's target network is updated every
        ``target_update_interval`` gradient steps; ``learning_starts`` and the exploration rate play no role.

        :param datasets: one dataset shared by every member, or one per member (datasets or ``.npz`` paths; one given to
            several members, the same object or path, is stored once)
        :param gradient_steps: gradient steps of each member
        :param evaluation: the thesis's evaluation protocol, or ``None``
        :param tensorboard_log: folder of the members' TensorBoard folders, or ``None``
        :param log_interval: gradient steps between log dumps
        :param checkpoint_dir: folder of the checkpoint (resumes from one found there)
        :param checkpoint_interval: gradient steps between checkpoints (default: 10 a run)
        :param progress_bar: show a progress bar
        :return: the fleet
        """
        self._check_run_args(gradient_steps, log_interval, checkpoint_dir, checkpoint_interval)
        if self.double_sample:
            raise ValueError(f"{self.algo} needs a second next state per transition, which datasets lack; train it online")
        self.mode = "offline"
        self._load_datasets(datasets)
        assert self.buffer is not None
        resumed = self._try_resume(checkpoint_dir, "offline", gradient_steps, evaluation)
        if not resumed:
            self._start(gradient_steps, evaluation)
        self._open_run(tensorboard_log, evaluation, resumed)
        interval = checkpoint_interval or max(1, gradient_steps // 10)
        rows = self._member_rows
        sizes = self.buffer.row_sizes[rows].unsqueeze(1)  # type: ignore[index]
        bar = self._progress(progress_bar, gradient_steps)
        try:
            while self.num_timesteps < gradient_steps:
                self.update(self.buffer.sample(self.streams.indices(sizes), rows))
                self.num_timesteps += 1
                if self.q_target is not None and self.num_timesteps % (self.target_update_interval or 1) == 0:
                    self._sync_target()
                if evaluation is not None and evaluation.due(self.num_timesteps):
                    self._evaluate(evaluation)
                self._after_step(log_interval, checkpoint_dir, interval, bar)
            self._finish(evaluation, checkpoint_dir, log_interval)
        finally:
            self._close_run(bar)
        return self

    def _load_datasets(self, datasets: Any) -> None:
        items = list(datasets) if isinstance(datasets, (list, tuple)) else [datasets]
        if len(items) not in (1, self.n_members):
            raise ValueError(f"`datasets` must hold one dataset or one per member ({self.n_members}), got {len(items)}")
        # a dataset given to several members (the same object, or the same path) is stored once, in one row
        keys = [id(item) if isinstance(item, TransitionDataset) else os.fspath(item) for item in items]
        row_of: dict[Any, int] = {}
        firsts: list[TransitionDataset | str | os.PathLike] = []  # the first member given each distinct dataset
        for key, item in zip(keys, items, strict=True):
            if key not in row_of:
                row_of[key] = len(firsts)
                firsts.append(item)
        loaded = [item if isinstance(item, TransitionDataset) else TransitionDataset.load(item) for item in firsts]
        for dataset in loaded:
            dataset.check_spaces(self.observation_space, self.action_space)
        longest = max(len(dataset) for dataset in loaded)
        buffer = FleetReplayBuffer(len(loaded), longest, self.obs_dim, self.device, self.handle_timeout_termination)
        for row, dataset in enumerate(loaded):
            done = dataset.terminated if self.handle_timeout_termination else dataset.terminated | dataset.truncated
            buffer.fill_row(
                row, dataset.observations, dataset.next_observations, dataset.actions.reshape(-1), dataset.rewards, done
            )
        buffer.row_sizes = th.tensor([len(dataset) for dataset in loaded], device=self.device)
        buffer.full = True
        self.buffer = buffer
        rows = [row_of[key] for key in keys] if len(keys) > 1 else [0] * self.n_members
        self._member_rows = th.tensor(rows, dtype=th.int64, device=self.device)

    @staticmethod
    def _check_run_args(total: int, log_interval: int, checkpoint_dir: Any, checkpoint_interval: int | None) -> None:
        for name, value in (("total_timesteps", total), ("log_interval", log_interval)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"`{name}` must be an integer >= 1 (got {value!r})")
        if checkpoint_interval is not None and (
            not isinstance(checkpoint_interval, (int, np.integer)) or checkpoint_interval < 1
        ):
            raise ValueError(f"`checkpoint_interval` must be an integer >= 1 or None (got {checkpoint_interval!r})")

    def _start(self, total: int, evaluation: FleetEvaluation | None) -> None:
        self.num_timesteps = 0
        self.start_time = time.time()
        if evaluation is not None:
            evaluation.schedule(0, total, self.n_members)

    def _open_run(self, tensorboard_log: Any, evaluation: FleetEvaluation | None, resumed: bool) -> None:
        """Open the logs (a resumed run's go on after its checkpoint's step), and evaluate a new run before any training."""
        self.logs.open(self._tb_folders(tensorboard_log), purge_step=self.num_timesteps + 1 if resumed else None)
        if not resumed and evaluation is not None:
            self._evaluate(evaluation)

    def _after_step(self, log_interval: int, checkpoint_dir: Any, checkpoint_interval: int, bar: Any) -> None:
        if self.num_timesteps % log_interval == 0:
            self._dump(self.num_timesteps)
        if checkpoint_dir is not None and self.num_timesteps % checkpoint_interval == 0:
            self.save_checkpoint(checkpoint_dir)
        if bar is not None:
            bar.update(1)

    def _close_run(self, bar: Any) -> None:
        if bar is not None:
            bar.close()
        self.logs.close()

    def _finish(self, evaluation: FleetEvaluation | None, checkpoint_dir: Any, log_interval: int) -> None:
        if evaluation is not None and evaluation.n_done < evaluation.n_evals:
            self._evaluate(evaluation)  # the last, after the final updates
        elif self.num_timesteps % log_interval != 0:
            self._dump(self.num_timesteps)
        if checkpoint_dir is not None:
            self.save_checkpoint(checkpoint_dir)

    def _tb_folders(self, tensorboard_log: Any) -> list[str | os.PathLike] | None:
        if tensorboard_log is None:
            return None
        if isinstance(tensorboard_log, (list, tuple)):
            return list(tensorboard_log)
        return [Path(tensorboard_log) / name for name in self.names]

    @staticmethod
    def _progress(enabled: bool, total: int) -> Any:
        if not enabled:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=total, unit="step", smoothing=0.05)
