"""A second, independent next state from every (s, a): double sampling for Bellman residual minimization."""

import copy
import sys
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.core import ActType, ObsType
from gymnasium.envs.classic_control import (
    AcrobotEnv,
    CartPoleEnv,
    Continuous_MountainCarEnv,
    MountainCarEnv,
    PendulumEnv,
)
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

from sb3_dbrm.wrappers.random_action import RandomActionWrapper

SECOND_SAMPLE_KEY = "second_sample"

# What a step can change, for the classes whose state is known: these attributes are saved before the second
# sample's step and put back after it. Exact types only: a subclass may keep more state.
STEP_STATE: dict[type, tuple[str, ...]] = {
    TimeLimit: ("_elapsed_steps",),
    OrderEnforcing: (),
    PassiveEnvChecker: ("checked_step", "checked_data_reuse", "_previous_data"),
    RandomActionWrapper: (),
    CartPoleEnv: ("state", "steps_beyond_terminated"),
    AcrobotEnv: ("state",),
    MountainCarEnv: ("state",),
    Continuous_MountainCarEnv: ("state",),
    PendulumEnv: ("state", "last_u"),
}
# The generators a step of these classes may draw from: the second sample draws from its own streams instead.
STEP_RNGS: dict[type, tuple[str, ...]] = {RandomActionWrapper: ("_noise_rng",)}
ENV_RNG = "_np_random"  # every gym.Env's own generator


def register_step_state(cls: type, attributes: tuple[str, ...], rngs: tuple[str, ...] = ()) -> None:
    """
    Declare what a step of ``cls`` changes, so that :class:`DoubleSampleWrapper` snapshots it cheaply.

    :param cls: an env or wrapper class (matched exactly, not its subclasses)
    :param attributes: the attributes a step may rebind or change (arrays are copied, other values kept)
    :param rngs: the attributes holding ``np.random.Generator`` s a step may draw from (an env's own
        ``_np_random`` is always included)
    """
    STEP_STATE[cls] = tuple(attributes)
    if rngs:
        STEP_RNGS[cls] = tuple(rngs)


def _declare_rl_zoo3_time_limit() -> None:
    # Importing rl-zoo3 replaces gymnasium's TimeLimit, for every later gym.make, by a subclass with the same step
    # state; declared here only once rl-zoo3 is imported, which this module never does itself
    patches = sys.modules.get("rl_zoo3.gym_patches")
    if patches is not None:
        STEP_STATE.setdefault(patches.PatchedTimeLimit, STEP_STATE[TimeLimit])


def _layers(env: gym.Env) -> list[gym.Env]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def _name(env: gym.Env) -> str:
    return " < ".join(type(layer).__name__ for layer in _layers(env))


class DoubleSampleWrapper(gym.Wrapper[ObsType, ActType, ObsType, ActType], gym.utils.RecordConstructorArgs):
    """
    At every step, also draw a second next state s'' from the same (s, a), independently of the first (Baird 1995).

    Before the env steps, the wrapper takes a snapshot of it, steps the snapshot with the same action and
    reports the outcome in ``info["second_sample"]``: a dict with ``next_observation``, ``reward``,
    ``terminated`` and ``truncated``. The second step draws its randomness (the env's ``np_random``, the
    noise of a :class:`~sb3_dbrm.wrappers.RandomActionWrapper`) from the wrapper's own streams, so s'' ~
    P(s, a) independently of s'; the first trajectory is untouched: the env then steps from exactly the
    state, and with exactly the generators, it had before, as if the wrapper were not there.

    Snapshots come in two kinds (``self.snapshot``; ``self.undeclared`` names the layers that force a copy):

    - ``"state"``: every layer of the wrapped chain is of a class whose step state is known
      (:data:`STEP_STATE`: gymnasium's classic-control envs, ``TimeLimit`` (and rl-zoo3's patched one), ``OrderEnforcing``,
      ``PassiveEnvChecker``, ``RandomActionWrapper``; others through :func:`register_step_state`).
      The few attributes a step changes are saved and put back, the generators swapped: microseconds.
    - ``"copy"``: any other env is deep-copied (``copy.deepcopy``) at every step and the copy stepped,
      with every generator a layer holds as an attribute reseeded from the wrapper's stream (generators
      hidden deeper, inside a simulator object, are not found and would repeat the first sample's draws).
      An env that cannot be deep-copied is a ``TypeError`` at construction.

    Put it inside ``Monitor`` (as :class:`sb3_dbrm.DSBRM` does for the envs it wraps): a monitor below it
    would be deep-copied at every step. ``reset(seed=s)`` seeds the wrapper's streams from the child
    ``np.random.SeedSequence(s).spawn(2)[1]`` (the noise wrapper uses the child ``spawn(1)[0]``), so the
    second samples are reproducible and independent of both. A reset without a seed keeps the streams.

    :param env: the environment to draw second samples from
    """

    def __init__(self, env: gym.Env[ObsType, ActType]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        layers = _layers(env)
        _declare_rl_zoo3_time_limit()
        self.undeclared = [
            f"{type(layer).__module__}.{type(layer).__qualname__}" for layer in layers if type(layer) not in STEP_STATE
        ]
        self.snapshot = "copy" if self.undeclared else "state"
        if self.snapshot == "state":
            # (layer, attribute) of every generator a step may use, in a fixed order: one stream each
            self._rng_slots = [(layer, name) for layer in layers for name in STEP_RNGS.get(type(layer), ())]
            self._rng_slots.append((env.unwrapped, ENV_RNG))
        else:
            self._copy(env)  # fail now, not at the first step
            self._rng_slots = []
        self._seed_streams(None)

    def _seed_streams(self, seed: int | None) -> None:
        root = np.random.SeedSequence(seed).spawn(2)[1] if seed is not None else np.random.SeedSequence()
        children = root.spawn(len(self._rng_slots) + 1)
        self._streams = [np.random.default_rng(child) for child in children[:-1]]
        self._copy_rng = np.random.default_rng(children[-1])  # seeds the generators of each deep copy

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[ObsType, dict[str, Any]]:
        """Reset the env; a ``seed`` also reseeds the second samples' streams."""
        result = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._seed_streams(seed)
        return result

    def step(self, action: ActType) -> tuple[ObsType, SupportsFloat, bool, bool, dict[str, Any]]:
        """Draw the second sample from a snapshot, then step the env itself; the second is in ``info``."""
        second = self._second_sample(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[SECOND_SAMPLE_KEY] = second
        return obs, reward, terminated, truncated, info

    def _second_sample(self, action: ActType) -> dict[str, Any]:
        if self.snapshot == "copy":
            clone = self._copy(self.env)
            for layer in _layers(clone):
                for name, value in list(vars(layer).items()):
                    if isinstance(value, np.random.Generator):
                        setattr(layer, name, np.random.default_rng(self._copy_rng.integers(2**63)))
            obs, reward, terminated, truncated, _ = clone.step(action)
        else:
            saved = [(layer, name, getattr(layer, name)) for layer in _layers(self.env) for name in STEP_STATE[type(layer)]]
            saved += [(layer, name, getattr(layer, name)) for layer, name in self._rng_slots]
            for (layer, name), stream in zip(self._rng_slots, self._streams, strict=True):
                setattr(layer, name, stream)
            for layer, name, value in saved:
                if isinstance(value, np.ndarray):  # a step may write into the state array
                    setattr(layer, name, value.copy())
            try:
                obs, reward, terminated, truncated, _ = self.env.step(action)
            finally:
                for layer, name, value in saved:
                    setattr(layer, name, value)
        return {
            "next_observation": obs,
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        }

    @staticmethod
    def _copy(env: gym.Env) -> gym.Env:
        try:
            return copy.deepcopy(env)
        except Exception as error:
            raise TypeError(
                f"DoubleSampleWrapper draws second samples from a deep copy of {_name(env)}, which cannot be "
                f"deep-copied: {error}. Declare what its step changes with register_step_state(cls, attributes) "
                "to snapshot it without copying."
            ) from error
