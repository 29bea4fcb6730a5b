"""
Benchmark: the thesis's evaluation protocol as one vectorized batch vs SB3's ``evaluate_policy``.

Both play 100 episodes of the same ε-greedy policy (ε = 0.02) on one torch thread: ``evaluate_policy``
one episode after another (its own ε-greedy through ``DQN.predict``), the protocol all episodes at once with
one batched forward pass per step. The policies: an untrained, seeded DBRM network (the class defaults: 64-64 tanh
with a dueling head) in each
classic-control environment, whose CartPole episodes last about 10 steps, and a linear Q-network set to
balance the pole (Q(s, right) - Q(s, left) = θ + dθ/dt), whose episodes mostly last the full 500 steps,
as a trained agent's do. Each timing is the best of ``--repeats`` after a warm-up::

    python benchmarks/evaluation.py [--episodes 100] [--repeats 3]
"""

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_dbrm import DBRM
from sb3_dbrm.common.evaluation import VectorizedEvaluator

ENVS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")


def balancing_cartpole(seed: int) -> DBRM:
    """A linear Q-network whose greedy action pushes the cart toward the pole's fall: a near-perfect policy."""
    model = DBRM("MlpPolicy", "CartPole-v1", seed=seed, policy_kwargs=dict(net_arch=[]))
    with th.no_grad():
        layer = model.q_net.q_net[0]
        layer.weight.zero_()
        layer.bias.zero_()
        layer.weight[1] = th.tensor([0.0, 0.0, 1.0, 1.0])
    return model


def best_time(function: Callable[[], object], repeats: int) -> float:
    """Best wall-clock time of ``repeats`` calls, after one untimed call."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    print(f"{args.episodes} episodes, eps = 0.02, best of {args.repeats}, torch threads: 1")
    header = ("env", "env steps (SB3 / ours)", "evaluate_policy (s)", "vectorized (s)", "speed-up")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("-" * (len(name) + 2) for name in header) + "|")
    cases = [(env_id, env_id, DBRM("MlpPolicy", env_id, seed=args.seed)) for env_id in ENVS]
    cases.append(("CartPole-v1, balancing", "CartPole-v1", balancing_cartpole(args.seed)))
    for label, env_id, model in cases:
        model.exploration_rate = 0.02  # DQN.predict(deterministic=False) is ε-greedy with this rate
        vec_env = make_vec_env(env_id, n_envs=1, seed=args.seed)
        episodes: list[int] = []

        def sequential(vec_env=vec_env, model=model, episodes=episodes) -> None:
            _, lengths = evaluate_policy(
                model, vec_env, n_eval_episodes=args.episodes, deterministic=False, return_episode_rewards=True
            )
            episodes[:] = lengths  # type: ignore[assignment]

        evaluator = VectorizedEvaluator(env_id, n_episodes=args.episodes, epsilon=0.02, max_episode_steps=1_000)
        sequential_seconds = best_time(sequential, args.repeats)
        vectorized_seconds = best_time(
            lambda evaluator=evaluator, model=model: evaluator.evaluate(model, args.seed), args.repeats
        )
        steps = int(evaluator.evaluate(model, args.seed).lengths.sum())
        evaluator.close()
        ratio = sequential_seconds / vectorized_seconds
        steps_column = f"{int(np.sum(episodes))} / {steps}"
        print(f"| {label} | {steps_column:>22} | {sequential_seconds:>19.3f} | {vectorized_seconds:>14.3f} | {ratio:>7.1f}x |")


if __name__ == "__main__":
    main()
