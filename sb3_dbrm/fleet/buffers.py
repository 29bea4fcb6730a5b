"""
The fleet's replay buffers (one per member, stored as stacked tensors) and each member's own random streams.

Every member adds one transition per step (the fleet steps in lockstep and never stores a transition that
crosses an episode boundary), so the members share the write position and the fill level, as K SB3
``ReplayBuffer`` of the same size would; offline, each member reads its own dataset (or a shared one). DSBRM's
buffers also hold each transition's second sample, as ``DoubleSampleReplayBuffer`` does.
"""

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch as th

# spawn keys of a member's streams, children of SeedSequence(member seed) (the second samples' noise: fleet/envs.py)
SAMPLING_STREAM = 101
EXPLORATION_STREAM = 102


class FleetBatch(NamedTuple):
    """
    One minibatch per member, each of shape (K, batch, ...).

    :param observations: s, (K, B, obs_dim)
    :param actions: a, (K, B, 1) int64
    :param next_observations: s', (K, B, obs_dim)
    :param dones: 1 where s' is terminal (time-limit truncations are not, unless stored as terminal), (K, B, 1)
    :param rewards: r, (K, B, 1)
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor


class FleetDoubleBatch(NamedTuple):
    """
    One minibatch per member with each transition's second sample (r'', s'', done''), drawn from the same (s, a).

    The first five fields are :class:`FleetBatch`'s, as ``DoubleSampleReplayBufferSamples`` extends SB3's samples.

    :param observations: s, (K, B, obs_dim)
    :param actions: a, (K, B, 1) int64
    :param next_observations: s', (K, B, obs_dim)
    :param dones: 1 where s' is terminal, (K, B, 1)
    :param rewards: r', (K, B, 1)
    :param second_next_observations: s'', (K, B, obs_dim)
    :param second_dones: 1 where s'' is terminal, (K, B, 1)
    :param second_rewards: r'', (K, B, 1)
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    second_next_observations: th.Tensor
    second_dones: th.Tensor
    second_rewards: th.Tensor

    def second_sample(self) -> FleetBatch:
        """The same (s, a) with the second sample's (r'', s'', done'') in place of the first's."""
        return FleetBatch(
            self.observations, self.actions, self.second_next_observations, self.second_dones, self.second_rewards
        )


class FleetReplayBuffer:
    """
    ``n_rows`` circular buffers of transitions, one per member (or one per dataset shared by members).

    A transition is one row of a (n_rows, buffer_size, 2 obs_dim + 3) float32 tensor: s, s', a, r, done,
    so that a minibatch is one gather of whole rows (one cache line each), not one per field. Actions are
    stored as floats, exact for any Discrete space of fewer than 2^24 actions.

    Time limits as SB3's ``ReplayBuffer`` with ``handle_timeout_termination``: a truncation that is not a
    termination is stored with ``done = 0`` (the target bootstraps from s'), unless
    ``handle_timeout_termination=False``, which stores every episode end as terminal.

    With ``second_sample`` (DSBRM) a row goes on with s'', r'', done'' (3 obs_dim + 5 floats), and :meth:`sample`
    returns a :class:`FleetDoubleBatch`. The second sample is drawn at the first's elapsed step, so its time-limit
    truncation is the first's: ``done''`` is its termination, or also the truncation without
    ``handle_timeout_termination``, as ``DoubleSampleReplayBuffer`` reads it.

    :param n_rows: buffers (K online)
    :param buffer_size: transitions per buffer
    :param obs_dim: observation size
    :param device: where the buffers live
    :param handle_timeout_termination: bootstrap through time-limit truncations
    :param second_sample: also store a second next state, reward and termination per transition
    """

    def __init__(
        self,
        n_rows: int,
        buffer_size: int,
        obs_dim: int,
        device: th.device | str = "cpu",
        handle_timeout_termination: bool = True,
        second_sample: bool = False,
    ) -> None:
        self.n_rows = n_rows
        self.buffer_size = buffer_size
        self.obs_dim = obs_dim
        self.device = th.device(device)
        self.handle_timeout_termination = handle_timeout_termination
        self.second_sample = second_sample
        # s, s', a, r', done' [, s'', r'', done'']
        self.width = 2 * obs_dim + 3 + (obs_dim + 2 if second_sample else 0)
        self.data = th.zeros(n_rows, buffer_size, self.width, device=device)
        self.pos = 0
        self.full = False
        # per-row fill level, for datasets of different lengths (None: all rows share pos / full)
        self.row_sizes: th.Tensor | None = None

    def size(self) -> int:
        """Transitions in each buffer."""
        return self.buffer_size if self.full else self.pos

    def add(
        self,
        observations: np.ndarray,
        next_observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        second: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """
        Store one transition in every buffer (arrays of shape (K, ...)).

        :param observations: s
        :param next_observations: s' (the real last observation at an episode's end)
        :param actions: a
        :param rewards: r
        :param terminated: the episode ended in a terminal state
        :param truncated: the episode ended at the time limit
        :param second: with ``second_sample``, the second sample's ``(s'', r'', terminated'')`` from the same (s, a)
        """
        if (second is not None) != self.second_sample:
            raise ValueError("a second sample is stored exactly when the buffer was made with second_sample=True")
        done = terminated if self.handle_timeout_termination else np.logical_or(terminated, truncated)
        columns = [observations, next_observations, np.stack([actions, rewards, done], axis=1)]
        if second is not None:
            second_observations, second_rewards, second_terminated = second
            # drawn at the same elapsed step: the first's truncation is the second's
            second_done = second_terminated if self.handle_timeout_termination else np.logical_or(second_terminated, truncated)
            columns += [second_observations, np.stack([second_rewards, second_done], axis=1)]
        row = np.concatenate(columns, axis=1, dtype=np.float32)
        self.data[:, self.pos] = th.from_numpy(row).to(self.device)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def fill_row(
        self,
        row: int,
        observations: np.ndarray,
        next_observations: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """
        Write a whole dataset into buffer ``row`` (from its start).

        :param row: the buffer row
        :param observations: s, (n, obs_dim)
        :param next_observations: s', (n, obs_dim)
        :param actions: a, (n,)
        :param rewards: r, (n,)
        :param dones: whether s' is terminal for the target, (n,)
        """
        if self.second_sample:
            raise ValueError("datasets hold no second samples: fill_row is for buffers without them")
        n = len(actions)
        columns = [observations.reshape(n, -1), next_observations.reshape(n, -1), np.stack([actions, rewards, dones], 1)]
        self.data[row, :n] = th.from_numpy(np.concatenate(columns, axis=1, dtype=np.float32)).to(self.device)

    def sample(self, indices: th.Tensor, rows: th.Tensor | None = None) -> FleetBatch | FleetDoubleBatch:
        """
        Gather each member's transitions.

        :param indices: (K, B) positions in each member's buffer
        :param rows: (K,) the buffer row each member reads (default: row k for member k)
        :return: the batch, a :class:`FleetDoubleBatch` with ``second_sample``
        """
        if rows is None:
            rows = th.arange(indices.shape[0], device=indices.device)
        k, b = indices.shape
        d, width = self.obs_dim, self.width
        flat = (indices + rows.unsqueeze(1) * self.buffer_size).view(-1)
        batch = self.data.view(-1, width).index_select(0, flat).view(k, b, width)
        first = FleetBatch(
            batch[..., :d],
            batch[..., 2 * d : 2 * d + 1].long(),
            batch[..., d : 2 * d],
            batch[..., 2 * d + 2 : 2 * d + 3],
            batch[..., 2 * d + 1 : 2 * d + 2],
        )
        if not self.second_sample:
            return first
        second = 2 * d + 3  # where the second sample's columns start
        return FleetDoubleBatch(
            *first,
            batch[..., second : second + d],
            batch[..., second + d + 1 : second + d + 2],
            batch[..., second + d : second + d + 1],
        )

    def member_arrays(self, row: int) -> dict[str, np.ndarray]:
        """
        Row ``row``'s stored transitions in insertion order, as numpy arrays.

        :param row: the buffer row
        :return: ``observations``, ``next_observations``, ``actions``, ``rewards``, ``dones`` and, with
            ``second_sample``, ``second_next_observations``, ``second_rewards``, ``second_dones``
        """
        size = self.size() if self.row_sizes is None else int(self.row_sizes[row])
        order = np.arange(size) if not self.full else (np.arange(self.buffer_size) + self.pos) % self.buffer_size
        data, d = self.data[row].cpu().numpy()[order], self.obs_dim
        arrays = {
            "observations": data[:, :d],
            "next_observations": data[:, d : 2 * d],
            "actions": data[:, 2 * d].astype(np.int64),
            "rewards": data[:, 2 * d + 1],
            "dones": data[:, 2 * d + 2],
        }
        if self.second_sample:
            second = 2 * d + 3
            arrays["second_next_observations"] = data[:, second : second + d]
            arrays["second_rewards"] = data[:, second + d]
            arrays["second_dones"] = data[:, second + d + 1]
        return arrays

    def state_dict(self) -> dict:
        """Everything, for a checkpoint."""
        return {"data": self.data, "pos": self.pos, "full": self.full, "row_sizes": self.row_sizes}

    def load_state_dict(self, state: dict) -> None:
        """
        Restore a checkpoint's buffers.

        :param state: from :meth:`state_dict`
        """
        self.data.copy_(state["data"])
        self.pos, self.full, self.row_sizes = int(state["pos"]), bool(state["full"]), state["row_sizes"]


class MemberStreams:
    """
    Each member's own random numbers: minibatch positions, and ε-greedy's coin and random action.

    Member k draws from generators seeded with children of ``SeedSequence(seed_k)``, so its draws depend
    on its seed only, not on the fleet it is in. Draws come in blocks (one numpy call per member per
    ``block`` steps) and are handed out as tensors, one step at a time.

    :param seeds: one seed per member
    :param batch_size: transitions per minibatch
    :param n_actions: size of the Discrete action space (actions ``start .. start + n - 1``)
    :param action_start: the action space's ``start``
    :param device: where the draws are handed out
    :param block: steps per block
    """

    def __init__(
        self,
        seeds: Sequence[int],
        batch_size: int,
        n_actions: int,
        action_start: int = 0,
        device: th.device | str = "cpu",
        block: int = 256,
    ) -> None:
        self.batch_size = batch_size
        self.n_actions = n_actions
        self.action_start = action_start
        self.device = th.device(device)
        self.block = block
        self.sampling = [np.random.default_rng(np.random.SeedSequence(s, spawn_key=(SAMPLING_STREAM,))) for s in seeds]
        self.exploration = [np.random.default_rng(np.random.SeedSequence(s, spawn_key=(EXPLORATION_STREAM,))) for s in seeds]
        self._uniforms: th.Tensor | None = None  # (block, K, B) in [0, 1)
        self._uniforms_at = 0
        self._coins: np.ndarray | None = None  # (block, K)
        self._random_actions: np.ndarray | None = None  # (block, K)
        self._explore_at = 0

    def indices(self, sizes: int | th.Tensor) -> th.Tensor:
        """
        One minibatch of positions per member, uniform over its buffer's first ``sizes`` entries.

        :param sizes: the fill level (shared, or (K, 1) per member)
        :return: (K, B) int64
        """
        if self._uniforms is None or self._uniforms_at == self.block:
            draws = np.stack([rng.random((self.block, self.batch_size)) for rng in self.sampling], axis=1)
            self._uniforms = th.as_tensor(draws, device=self.device)
            self._uniforms_at = 0
        uniforms = self._uniforms[self._uniforms_at]
        self._uniforms_at += 1
        return (uniforms * sizes).long()

    def exploration_draws(self) -> tuple[np.ndarray, np.ndarray]:
        """
        This step's ε-greedy draws of every member: a uniform coin in [0, 1) and a uniform random action.

        :return: ``(coins, random_actions)``, each shape (K,)
        """
        if self._coins is None or self._explore_at == self.block:
            start, n = self.action_start, self.n_actions
            self._coins = np.stack([rng.random(self.block) for rng in self.exploration], axis=1)
            self._random_actions = np.stack([start + rng.integers(n, size=self.block) for rng in self.exploration], axis=1)
            self._explore_at = 0
        assert self._random_actions is not None
        at = self._explore_at
        self._explore_at += 1
        return self._coins[at], self._random_actions[at]

    def state_dict(self) -> dict:
        """Generators and the unused part of the current blocks."""
        return {
            "sampling": [rng.bit_generator.state for rng in self.sampling],
            "exploration": [rng.bit_generator.state for rng in self.exploration],
            "uniforms": self._uniforms,
            "uniforms_at": self._uniforms_at,
            "coins": self._coins,
            "random_actions": self._random_actions,
            "explore_at": self._explore_at,
        }

    def load_state_dict(self, state: dict) -> None:
        """
        Restore from :meth:`state_dict`.

        :param state: the state
        """
        for rng, rng_state in zip(self.sampling, state["sampling"], strict=True):
            rng.bit_generator.state = rng_state
        for rng, rng_state in zip(self.exploration, state["exploration"], strict=True):
            rng.bit_generator.state = rng_state
        self._uniforms = None if state["uniforms"] is None else state["uniforms"].to(self.device)
        self._uniforms_at = int(state["uniforms_at"])
        self._coins, self._random_actions = state["coins"], state["random_actions"]
        self._explore_at = int(state["explore_at"])
