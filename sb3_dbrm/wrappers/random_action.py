"""Inject transition noise through the action channel (thesis Section 4.2)."""

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.core import ActType, ObsType

from sb3_dbrm.common.checks import probability

SUPPORTED_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.Box)


class RandomActionWrapper(gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """
    With probability ``noise_level`` execute a uniformly random action instead of the commanded one.

    This is the stochasticity of the thesis's Section 4.2: at noise level 0.4, 60% of the executed
    actions are the commanded ones and 40% are drawn uniformly from the action space (a draw may
    coincide with the commanded action, so with ``n`` discrete actions the commanded action is
    executed with probability ``1 - p + p / n``). Unlike ε-greedy exploration the agent never sees
    the substitution: the noise is part of the transition kernel P(s, a). The executed action is
    reported in ``info["executed_action"]`` for diagnostics only.

    Random numbers come from the wrapper's own generator, not from the wrapped env's ``np_random``
    (which ``gym.Wrapper`` forwards to the inner env). ``reset(seed=s)`` seeds both: the env with
    ``s`` and the wrapper with a child stream of ``s`` (``np.random.SeedSequence(s).spawn(1)[0]``),
    so a seeded reset makes the whole noisy trajectory reproducible, two seeds give different noise,
    and the noise never consumes the env's own random numbers: the wrapped env starts its episodes
    from the same states as the unwrapped env with the same seed, and replaying the executed actions
    on the unwrapped env reproduces the noisy trajectory. A reset without a seed keeps the current
    generator (seeded from OS entropy if the env was never seeded).

    :param env: environment with a ``Discrete``, ``MultiDiscrete`` or bounded ``Box`` action space
    :param noise_level: probability p in [0, 1] of executing a uniformly random action
    """

    def __init__(self, env: gym.Env[ObsType, ActType], noise_level: float = 0.1) -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"RandomActionWrapper wraps a gymnasium.Env, got {env!r} ({type(env).__name__})")
        # True and "0.3" are refused, np.float32(0.3) is accepted
        level = probability("noise_level", noise_level)
        space = env.action_space
        if not isinstance(space, SUPPORTED_SPACES):
            raise TypeError(f"RandomActionWrapper supports Discrete, MultiDiscrete and Box action spaces, got {space}")
        if isinstance(space, spaces.Box) and not space.is_bounded("both"):
            raise ValueError(
                f"RandomActionWrapper needs a bounded Box action space to draw uniform actions from, "
                f"got {space} with low={space.low} and high={space.high}"
            )
        gym.utils.RecordConstructorArgs.__init__(self, noise_level=level)
        gym.Wrapper.__init__(self, env)
        self.noise_level = level
        self._noise_rng: np.random.Generator | None = None

    @property
    def noise_rng(self) -> np.random.Generator:
        """The generator of the noise, seeded from OS entropy on first use if no reset seeded it."""
        if self._noise_rng is None:
            self._noise_rng = np.random.default_rng()
        return self._noise_rng

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[ObsType, dict[str, Any]]:
        """Reset the env; a ``seed`` also reseeds the noise with a child stream of that seed."""
        result = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._noise_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        return result

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the commanded action or, with probability ``noise_level``, a uniform one."""
        executed = self._uniform_action() if self.noise_rng.random() < self.noise_level else action
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info["executed_action"] = executed
        return obs, reward, terminated, truncated, info

    def _uniform_action(self) -> Any:
        space, rng = self.action_space, self.noise_rng
        if isinstance(space, spaces.Discrete):
            return space.dtype.type(space.start + rng.integers(space.n))
        if isinstance(space, spaces.MultiDiscrete):
            return (space.start + rng.integers(space.nvec)).astype(space.dtype)
        assert isinstance(space, spaces.Box)
        if np.issubdtype(space.dtype, np.integer):
            return rng.integers(space.low, space.high, endpoint=True).astype(space.dtype)
        return rng.uniform(space.low, space.high).astype(space.dtype)
