"""Each member's action noise as :class:`~sb3_dbrm.wrappers.RandomActionWrapper` draws it, for K members at once."""

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

_UINT32_MASK = 0xFFFFFFFF
# spawn key, under SeedSequence(seed), of the generator of a member's action noise: the wrapper's reset(seed=s) seeds
# it with SeedSequence(s).spawn(1)[0]
NOISE_STREAM = (0,)
# and of its second samples' noise: DoubleSampleWrapper's reset(seed=s) seeds its streams from SeedSequence(s).spawn(2)[1]
# and gives the first of them to the noise wrapper below it (its only generator a classic-control step draws from)
SECOND_SAMPLE_NOISE_STREAM = (1, 0)
# numpy's Generator.random(): the top 53 bits of a raw 64-bit draw, scaled to [0, 1)
_DOUBLE_SCALE = 1.0 / 9007199254740992.0


class ActionNoise:
    """
    The action noise of :class:`~sb3_dbrm.wrappers.RandomActionWrapper` for K members, vectorized.

    Each noisy member has its own generator, seeded as the wrapper's ``reset(seed=s)`` seeds it
    (``np.random.default_rng(np.random.SeedSequence(s).spawn(1)[0])``), and executes the same
    actions as the wrapper: per step ``u = rng.random()`` and, if ``u < p``, ``start + rng.integers(n)``.
    Calling the generators once per member and step costs about 65 µs at K = 128, so the raw 64-bit
    outputs of each generator are drawn in blocks instead and turned into those two draws as numpy
    does: ``random()`` is the top 53 bits of one output, ``integers(n)`` is Lemire's bounded draw
    from numpy's 32-bit stream of PCG64 (the low half of one output, the high half kept for the
    next 32-bit draw). A member's generator thus runs ahead of the wrapper's by the block not yet
    used, which is part of :meth:`get_state`. Members of noise 0 own no generator and draw nothing.

    :param seeds: one seed per member
    :param noise_levels: one noise level per member, shape (K,)
    :param action_space: the members' action space, ``Discrete(n, start)`` with 2 <= n < 2**32
    :param block_size: how many raw outputs each refill draws
    :param stream: the spawn key of each member's generator under ``SeedSequence(seed)``: :data:`NOISE_STREAM`
        (the wrapper's), or :data:`SECOND_SAMPLE_NOISE_STREAM` (the noise of DSBRM's second samples)
    """

    def __init__(
        self,
        seeds: Sequence[int],
        noise_levels: np.ndarray,
        action_space: spaces.Discrete,
        block_size: int = 256,
        stream: tuple[int, ...] = NOISE_STREAM,
    ) -> None:
        self.n, self.start = int(action_space.n), int(action_space.start)
        assert 2 <= self.n < 2**32, f"the batched noise supports Discrete(n) with 2 <= n < 2**32, got {action_space}"
        # numpy's Lemire rejection threshold (2**32 - n) % n, the same as 2**32 % n
        self.threshold = (2**32 - self.n) % self.n
        self.levels = np.array(noise_levels, dtype=np.float64)
        self.members = np.flatnonzero(self.levels > 0)
        self.member_levels = self.levels[self.members]
        self.generators = [
            np.random.default_rng(np.random.SeedSequence(seeds[int(k)], spawn_key=stream)) for k in self.members
        ]
        self.block_size = block_size
        n_noisy = len(self.members)
        self.buffer = np.zeros((n_noisy, block_size), dtype=np.uint64)
        # an exhausted buffer: the first draw fills it, so a fresh fleet's generators are untouched
        self.position = np.full(n_noisy, block_size, dtype=np.int64)
        self.has_upper = np.zeros(n_noisy, dtype=bool)
        self.upper = np.zeros(n_noisy, dtype=np.uint64)
        self._offsets = np.arange(n_noisy) * block_size

    def apply(self, actions: np.ndarray) -> np.ndarray:
        """
        The executed actions: the commanded ones, each replaced by a uniform one with its member's probability.

        :param actions: commanded actions, int64 array of shape (K,)
        :return: executed actions, int64 array of shape (K,)
        """
        executed = actions.copy()
        if not self.members.size:
            return executed
        # a step takes at most two raw outputs of a member (one more per rare Lemire rejection)
        if self.position.max() > self.block_size - 2:
            self._refill(np.flatnonzero(self.position > self.block_size - 2).tolist())
        raw = self.buffer.reshape(-1)
        index = self._offsets + self.position
        uniform = (raw.take(index) >> 11).astype(np.float64) * _DOUBLE_SCALE
        replaced = uniform < self.member_levels
        if not replaced.any():
            self.position += 1
            return executed
        # the 32-bit draw of integers(n) for every member, kept only where the action is replaced
        following = raw.take(index + 1)
        kept = self.has_upper
        product = np.where(kept, self.upper, following & _UINT32_MASK) * np.uint64(self.n)
        fresh = replaced & ~kept
        self.position += 1 + fresh
        self.upper = np.where(fresh, following >> 32, self.upper)
        self.has_upper = kept ^ replaced
        if self.threshold:
            for i in np.flatnonzero(replaced & ((product & _UINT32_MASK) < self.threshold)):  # probability ~ n / 2**32
                while (int(product[i]) & _UINT32_MASK) < self.threshold:
                    product[i] = self._next_uint32(int(i)) * self.n
        draws = self.start + (product >> 32).astype(np.int64)
        executed[self.members] = np.where(replaced, draws, actions[self.members])
        return executed

    def _next_uint32(self, row: int) -> int:
        """The next output of a row's 32-bit stream: the kept high half, else the low half of a new raw output."""
        if self.has_upper[row]:
            self.has_upper[row] = False
            return int(self.upper[row])
        if self.position[row] >= self.block_size:
            self._refill([row])
        raw = int(self.buffer[row, self.position[row]])
        self.position[row] += 1
        self.upper[row] = raw >> 32
        self.has_upper[row] = True
        return raw & _UINT32_MASK

    def _refill(self, rows: Sequence[int]) -> None:
        for row in rows:
            left = self.buffer[row, self.position[row] :]
            fresh = self.generators[row].bit_generator.random_raw(self.block_size - left.size)
            self.buffer[row] = np.concatenate([left, fresh])
            self.position[row] = 0

    def sample(self, actions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """
        Executed actions with the noise drawn from ``rng`` instead of the members' generators.

        :param actions: commanded actions, int64 array of shape (K,)
        :param rng: the generator of the noise; the members' own generators are not touched
        :return: executed actions, int64 array of shape (K,)
        """
        executed = actions.copy()
        if len(self.members):
            replaced = self.members[rng.random(len(self.members)) < self.member_levels]
            executed[replaced] = self.start + rng.integers(self.n, size=replaced.size)
        return executed

    def get_state(self) -> dict[str, Any]:
        """The generators' states and the unused raw outputs, copied."""
        return {
            "generators": [generator.bit_generator.state for generator in self.generators],
            "buffer": self.buffer.copy(),
            "position": self.position.copy(),
            "has_upper": self.has_upper.copy(),
            "upper": self.upper.copy(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`get_state`."""
        if len(state["generators"]) != len(self.generators) or state["buffer"].shape != self.buffer.shape:
            raise ValueError("the noise state was taken from a fleet with other noise levels")
        for generator, generator_state in zip(self.generators, state["generators"], strict=True):
            generator.bit_generator.state = copy.deepcopy(generator_state)
        for key in ("buffer", "position", "has_upper", "upper"):
            getattr(self, key)[...] = state[key]
