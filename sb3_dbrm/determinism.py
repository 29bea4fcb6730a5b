"""
How stochastic is an env, as DBRM sees it? (thesis Sections 3.2 and 6)

DBRM minimizes L(f; f) = ||f - Tf||² + γ² E[Var_{s'~P(s,a)} max_a' f(s', a')] (thesis Eq. 3.3, whose
second term the thesis writes with γ; expanding the square gives γ²), and is sound when
ε_dtmn = γ E_(s,a)[Var_{s'~P(s,a)} V(s')] is small (Proposition 3.1). :func:`check` estimates both
by double sampling, which the thesis notes deterministic envs give for free: it clones the env at
states visited by a policy, steps every clone with the same action and compares the next states.

``python -m sb3_dbrm check-determinism ENV_ID [--env-kwargs noise_level:0.2] [--model PATH]``
"""

import argparse
import ast
import copy
import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dbrm.common.checks import int_at_least
from sb3_dbrm.wrappers import RandomActionWrapper


@dataclass
class DeterminismReport:
    """
    What :func:`check` measured on the (s, a) pairs it tried.

    :param env: name of the env
    :param n_pairs: number of (s, a) pairs tried
    :param n_repeats: clones stepped per pair
    :param fraction_stochastic: fraction of pairs whose next observation differed between clones
    :param mean_next_state_variance: mean over pairs of the total variance of the next observation
        (sum over its components of the unbiased variance across clones)
    :param epsilon_dtmn: γ times the mean over pairs of the unbiased variance of V(s') = max_a Q(s', a)
        (0 at terminal s'), the estimate of ε_dtmn for the model's V; ``None`` without a model
    :param bias_term: the mean over pairs of the unbiased variance of the target r + γ (1 - done) max_a' f(s', a')
        of the model's f: what DBRM's objective E[δ²] adds to the squared Bellman error at f (the double-sampling
        bias, γ² E[Var max_a' f(s', a')] where reward and termination are deterministic given (s, a));
        ``None`` without a model
    :param gamma: the model's discount factor, ``None`` without a model
    :param expected_fraction_stochastic: for an env with one
        :class:`~sb3_dbrm.wrappers.RandomActionWrapper` over a ``Discrete`` action space, what
        ``fraction_stochastic`` should be if that noise is the env's only randomness
        (:func:`expected_fraction_stochastic`); ``None`` otherwise
    """

    env: str
    n_pairs: int
    n_repeats: int
    fraction_stochastic: float
    mean_next_state_variance: float
    epsilon_dtmn: float | None = None
    bias_term: float | None = None
    gamma: float | None = None
    expected_fraction_stochastic: float | None = None

    def __str__(self) -> str:
        rows = [
            ("env", self.env),
            ("(s, a) pairs", f"{self.n_pairs}, {self.n_repeats} clones each"),
            ("fraction_stochastic", f"{self.fraction_stochastic:.4f}"),
        ]
        if self.expected_fraction_stochastic is not None:
            rows.append(("  expected from the noise", f"{self.expected_fraction_stochastic:.4f}"))
        rows.append(("mean_next_state_variance", f"{self.mean_next_state_variance:.6g}"))
        if self.epsilon_dtmn is None:
            rows.append(("epsilon_dtmn", "n/a (no model given)"))
        else:
            rows.append(("epsilon_dtmn", f"{self.epsilon_dtmn:.6g} (gamma = {self.gamma})"))
            rows.append(("bias_term", f"{self.bias_term:.6g} (Var of r + gamma max_a' f(s', a'))"))
        return "\n".join(f"{name:<26}{value}" for name, value in rows)


def expected_fraction_stochastic(noise_level: float, n_actions: int, n_repeats: int) -> float:
    """
    Expected fraction of (s, a) whose next states differ across ``n_repeats`` clones under action noise.

    Each clone executes a with probability 1 - p + p/n and each other action with probability p/n;
    the next states agree only if all clones executed the same action (assuming distinct actions
    lead to distinct next states), so the fraction is 1 - (1 - p + p/n)^R - (n - 1) (p/n)^R.

    :param noise_level: p of :class:`~sb3_dbrm.wrappers.RandomActionWrapper`
    :param n_actions: n, the size of the ``Discrete`` action space
    :param n_repeats: R, the clones per (s, a)
    """
    p, n = noise_level, n_actions
    return 1.0 - (1.0 - p + p / n) ** n_repeats - (n - 1) * (p / n) ** n_repeats


def _env_name(env: gym.Env) -> str:
    name = env.spec.id if env.spec is not None else str(env)
    noise = [layer.noise_level for layer in _layers(env) if isinstance(layer, RandomActionWrapper)]
    return name + "".join(f" (noise_level={level})" for level in noise)


def _layers(env: gym.Env) -> list[gym.Env]:
    layers = [env]
    while isinstance(layers[-1], gym.Wrapper):
        layers.append(layers[-1].env)
    return layers


def clone_env(env: gym.Env, rng: np.random.Generator) -> gym.Env:
    """
    A deep copy of ``env`` whose random generators are reseeded from ``rng``.

    ``copy.deepcopy`` also copies every ``np.random.Generator`` (the env's ``np_random``, a
    wrapper's noise), so plain clones would replay the same random draws and look deterministic.
    Every generator held as an attribute by a layer of the wrapper chain gets an independent seed
    instead: the clones then sample s' ~ P(s, a) independently, the double sampling the check
    simulates. Generators hidden deeper (inside a simulator object) are not found.

    :param env: env to clone in its current state
    :param rng: source of the clones' seeds
    :return: the clone
    """
    try:
        clone = copy.deepcopy(env)
    except Exception as error:
        raise TypeError(
            f"the determinism check clones the env with copy.deepcopy, and {_env_name(env)} cannot be deep-copied: {error}"
        ) from error
    for layer in _layers(clone):
        for name, value in list(vars(layer).items()):
            if isinstance(value, np.random.Generator):
                setattr(layer, name, np.random.default_rng(rng.integers(2**63)))
    return clone


def _batch(observations: list[Any]) -> Any:
    if isinstance(observations[0], dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    return np.stack(observations)


def _values(model: Any, observations: list[Any]) -> np.ndarray:
    # V(s') = max_a' Q(s', a') of the model's online network
    obs_tensor, _ = model.policy.obs_to_tensor(_batch(observations))
    with th.no_grad():
        q_values = model.q_net(obs_tensor)
    return q_values.max(dim=1).values.cpu().numpy().astype(np.float64)


def check(
    env: gym.Env,
    n_states: int = 100,
    n_repeats: int = 10,
    model: Any | None = None,
    policy: Callable[[Any], Any] | None = None,
    seed: int = 0,
) -> DeterminismReport:
    """
    Estimate how stochastic ``env`` is by stepping clones of it from the same (s, a).

    Runs ``policy`` (uniformly random by default) from ``env.reset(seed=seed)`` for ``n_states``
    steps, resetting at episode ends. At every visited state it clones the env ``n_repeats`` times
    (:func:`clone_env`) and steps each clone with the same action: every action of a ``Discrete``
    action space, the policy's action for other spaces. ``env`` itself is reset and stepped.

    :param env: the env to check; it must survive ``copy.deepcopy``
    :param n_states: number of visited states to clone
    :param n_repeats: clones per (s, a), at least 2
    :param model: optional SB3 DQN-family model (``DQN``, ``DBRM``, ...) on raw observations of ``env``;
        its ``q_net`` gives V(s') and its ``gamma`` γ for ``epsilon_dtmn``
    :param policy: optional function from an observation to the action to move on with
    :param seed: seed of the reset, of the random policy and of the clones' generators
    :return: the report
    """
    if n_states < 1:
        raise ValueError(f"n_states must be at least 1, got {n_states}")
    if n_repeats < 2:
        raise ValueError(f"n_repeats must be at least 2 to compare next states, got {n_repeats}")
    rng = np.random.default_rng(seed)
    if policy is None:
        env.action_space.seed(seed)

        def policy(_obs: Any) -> Any:
            return env.action_space.sample()

    observation_space = env.observation_space

    next_obs: list[list[Any]] = []  # per (s, a): the clones' s'
    terminated: list[list[bool]] = []
    rewards: list[list[float]] = []
    obs, _ = env.reset(seed=seed)
    for _ in range(n_states):
        actions = range(env.action_space.n) if isinstance(env.action_space, spaces.Discrete) else [policy(obs)]
        for action in actions:
            outcomes = [clone_env(env, rng).step(action) for _ in range(n_repeats)]
            next_obs.append([outcome[0] for outcome in outcomes])
            terminated.append([bool(outcome[2]) for outcome in outcomes])
            rewards.append([float(outcome[1]) for outcome in outcomes])
        obs, _, done, truncated, _ = env.step(policy(obs))
        if done or truncated:
            obs, _ = env.reset()

    flat = np.array([[spaces.flatten(observation_space, o) for o in pair] for pair in next_obs], dtype=np.float64)
    differs = (flat != flat[:, :1]).any(axis=(1, 2))
    report = DeterminismReport(
        env=_env_name(env),
        n_pairs=len(next_obs),
        n_repeats=n_repeats,
        fraction_stochastic=float(differs.mean()),
        mean_next_state_variance=float(flat.var(axis=1, ddof=1).sum(axis=-1).mean()),
    )
    if model is not None:
        values = _values(model, [o for pair in next_obs for o in pair]).reshape(len(next_obs), n_repeats)
        values *= 1.0 - np.array(terminated, dtype=np.float64)
        report.gamma = float(model.gamma)
        # ε_dtmn = γ E_(s,a)[Var_{s'~P(s,a)} V(s')] (Proposition 3.1)
        report.epsilon_dtmn = report.gamma * float(values.var(axis=1, ddof=1).mean())
        # E[δ²] - (f - Tf)² = E_(s,a)[Var(r + γ (1 - done) max_a' f(s', a'))]: DBRM's bias at f (Eq. 3.3)
        targets = np.array(rewards, dtype=np.float64) + report.gamma * values
        targets -= targets[:, :1]  # the variance is unchanged, and exactly 0 where the clones agree
        report.bias_term = float(targets.var(axis=1, ddof=1).mean())
    noise = [layer for layer in _layers(env) if isinstance(layer, RandomActionWrapper)]
    if len(noise) == 1 and isinstance(env.action_space, spaces.Discrete):
        n_actions = int(env.action_space.n)
        report.expected_fraction_stochastic = expected_fraction_stochastic(noise[0].noise_level, n_actions, n_repeats)
    return report


def parse_env_kwargs(items: list[str]) -> dict[str, Any]:
    """
    rl-zoo3's ``key:value`` syntax: ``noise_level:0.2 render_mode:"human"``.

    Values are Python literals (``ast.literal_eval``); anything else is kept as a string.
    """
    kwargs: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"expected key:value, got {item!r}")
        try:
            kwargs[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kwargs[key] = value
    return kwargs


def make_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """
    ``gym.make(env_id, **env_kwargs)``, with ``noise_level`` turned into a RandomActionWrapper where the env lacks it.

    An id whose registration lists ``noise_level`` (the ``sb3_dbrm/Noisy*`` ids) receives it as a
    keyword; any other env (``MountainCar-v0``) is wrapped in
    :class:`~sb3_dbrm.wrappers.RandomActionWrapper` with that noise level. ``module:EnvId`` imports
    ``module`` first, as in ``gym.make``.

    :param env_id: registered env id
    :param env_kwargs: keyword arguments of the env, ``noise_level`` included
    :return: the env
    """
    kwargs = dict(env_kwargs or {})
    module, _, name = env_id.rpartition(":")
    if module:
        importlib.import_module(module)
    noise_level = None if "noise_level" in gym.spec(name).kwargs else kwargs.pop("noise_level", None)
    env = gym.make(name, **kwargs)
    return env if noise_level is None else RandomActionWrapper(env, noise_level=noise_level)


ALGOS = {
    "dbrm": "sb3_dbrm:DBRM",
    "dsbrm": "sb3_dbrm:DSBRM",
    "pnorm_dbrm": "sb3_dbrm:PNormDBRM",
    "dqn": "stable_baselines3:DQN",
}


def main(argv: list[str]) -> int:
    """``python -m sb3_dbrm check-determinism``: print the :class:`DeterminismReport` of an env."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dbrm check-determinism",
        description="Estimate how stochastic an env is by stepping deep copies of it from the same state and action.",
    )
    parser.add_argument(
        "env", help="env id, e.g. MountainCar-v0 or sb3_dbrm/NoisyMountainCar-v0 (module:EnvId imports module)"
    )
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="keyword arguments of the env; noise_level wraps an env that lacks it in RandomActionWrapper",
    )
    parser.add_argument("--n-states", type=int_at_least(1), default=100, help="visited states to clone (default: 100)")
    parser.add_argument("--n-repeats", type=int_at_least(2), default=10, help="clones per (state, action) (default: 10)")
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the env, the random policy and the clones")
    parser.add_argument("--model", help="saved DQN-family model (.zip) whose V(s') gives epsilon_dtmn and bias_term")
    parser.add_argument("--algo", choices=sorted(ALGOS), default="dbrm", help="class of --model (default: dbrm)")
    args = parser.parse_args(argv)

    try:
        env = make_env(args.env, parse_env_kwargs(args.env_kwargs))
    except (gym.error.Error, ValueError, TypeError) as error:
        parser.error(str(error))
    model = None
    if args.model is not None:
        # SB3's load also tries the path with .zip appended
        if not any(os.path.isfile(path) for path in (args.model, f"{args.model}.zip")):
            parser.error(f"--model {args.model}: no such file")
        module, _, cls = ALGOS[args.algo].partition(":")
        try:
            model = getattr(importlib.import_module(module), cls).load(args.model, device="cpu")
        except Exception as error:  # a file that is not a saved model of that class
            parser.error(f"--model {args.model}: not a saved {args.algo} model ({type(error).__name__}: {error})")
        if model.observation_space != env.observation_space:
            parser.error(
                f"--model {args.model}: its observation space {model.observation_space} is not the env's "
                f"{env.observation_space}"
            )
    print(check(env, n_states=args.n_states, n_repeats=args.n_repeats, model=model, seed=args.seed))
    env.close()
    return 0
