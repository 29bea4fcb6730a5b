"""What a fleet logs: per-member TensorBoard scalars, and the same values kept in memory for the tidy results."""

import os
from collections import deque
from pathlib import Path

import numpy as np
import pandas as pd


class MemberLogs:
    """
    Scalars of K members, each dumped at a step to its own TensorBoard folder and kept for :meth:`frame`.

    A fleet resumed from a checkpoint reopens its writers with ``purge_step`` (TensorBoard then drops what
    a killed run wrote after its checkpoint) and its in-memory record from the checkpoint, so the record of a
    resumed run equals that of an uninterrupted one.

    :param n_members: K
    :param stats_window_size: episodes over which ``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` average
    """

    def __init__(self, n_members: int, stats_window_size: int = 100) -> None:
        self.n_members = n_members
        self.episode_returns: list[deque[float]] = [deque(maxlen=stats_window_size) for _ in range(n_members)]
        self.episode_lengths: list[deque[int]] = [deque(maxlen=stats_window_size) for _ in range(n_members)]
        # (step, tag, values of shape (K,)), in the order recorded
        self.records: list[tuple[int, str, np.ndarray]] = []
        self._writers: list | None = None

    def open(self, folders: list[str | os.PathLike] | None, purge_step: int | None = None) -> None:
        """
        Start writing TensorBoard event files, one folder per member (``None``: keep the record in memory only).

        :param folders: one folder per member
        :param purge_step: after a resume, the first step that the killed run may have written past its checkpoint
        """
        self.close()
        if folders is None:
            return
        from torch.utils.tensorboard import SummaryWriter

        if len(folders) != self.n_members:
            raise ValueError(f"{len(folders)} TensorBoard folders for {self.n_members} members")
        self._writers = []
        for folder in folders:
            Path(folder).mkdir(parents=True, exist_ok=True)
            self._writers.append(SummaryWriter(log_dir=os.fspath(folder), purge_step=purge_step))

    def dump(self, step: int, scalars: dict[str, np.ndarray]) -> None:
        """
        Record and write each member's scalars at ``step``.

        :param step: the x-axis value (timesteps online, gradient steps offline)
        :param scalars: tag -> values of shape (K,) (NaN where a member has none)
        """
        for tag, values in scalars.items():
            self.records.append((step, tag, np.asarray(values, dtype=np.float64)))
        if self._writers is None:
            return
        for tag, values in scalars.items():
            for writer, value in zip(self._writers, np.asarray(values, dtype=np.float64).tolist(), strict=True):
                if value == value:  # not NaN
                    writer.add_scalar(tag, value, step)
        for writer in self._writers:
            writer.flush()

    def rollout_scalars(self) -> dict[str, np.ndarray]:
        """``rollout/ep_rew_mean`` and ``rollout/ep_len_mean`` of each member (NaN before its first episode)."""
        returns = [np.mean(values) if values else np.nan for values in self.episode_returns]
        lengths = [np.mean(values) if values else np.nan for values in self.episode_lengths]
        return {"rollout/ep_rew_mean": np.array(returns), "rollout/ep_len_mean": np.array(lengths)}

    def frame(self, member: int) -> pd.DataFrame:
        """
        Member ``member``'s record as :func:`~sb3_dbrm.experiments.results.read_scalars` reads TensorBoard logs.

        :param member: the member
        :return: columns ``step``, ``tag``, ``value`` (rows whose value is NaN left out)
        """
        rows = [(step, tag, float(values[member])) for step, tag, values in self.records if values[member] == values[member]]
        return pd.DataFrame(rows, columns=["step", "tag", "value"])

    def state_dict(self) -> dict:
        """The record and the episode windows, for a checkpoint."""
        return {
            "records": self.records,
            "episode_returns": [list(values) for values in self.episode_returns],
            "episode_lengths": [list(values) for values in self.episode_lengths],
        }

    def load_state_dict(self, state: dict) -> None:
        """
        Restore from :meth:`state_dict`.

        :param state: the state
        """
        self.records = list(state["records"])
        for window, values in zip(self.episode_returns, state["episode_returns"], strict=True):
            window.clear()
            window.extend(values)
        for lengths, values in zip(self.episode_lengths, state["episode_lengths"], strict=True):
            lengths.clear()
            lengths.extend(values)

    def close(self) -> None:
        """Close the event files."""
        if self._writers is not None:
            for writer in self._writers:
                writer.close()
        self._writers = None
