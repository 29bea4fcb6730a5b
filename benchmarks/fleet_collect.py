"""Dataset collection on the fleet against SB3's collect_dataset, measured in the same run (1 torch thread).

    python benchmarks/fleet_collect.py [--env CartPole-v1] [--members 10] [--steps 20000] [--rounds 1]

- Learning (``policy: learning``, the thesis's off-policy datasets): ``collect_datasets(fleet, learn=True)``
  with K members against one SB3 ``collect_dataset(model, learn=True)``, both at the thesis's DQN settings,
  timed over ``--steps`` steps after their ``learning_starts`` (every step an env step and a gradient step of
  every member), in agent-steps per second.
- Acting (``policy: trained``, the exploration buffer): the K greedy policies acting with random_action_prob 0.6
  against one SB3 model's ``collect_dataset(model, random_action_prob=0.6)``, over ``--steps`` steps.

Each contender runs once a round, in turn; each rate is the median over the rounds.
"""

import argparse
import os
import statistics
import time
from typing import Any

import gymnasium as gym
import torch as th
from stable_baselines3 import DQN

from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS
from sb3_dbrm.fleet import Fleet, collect_datasets
from sb3_dbrm.offline import collect_dataset

LEARNING_STARTS = THESIS_DQN_HYPERPARAMS["learning_starts"]


class StepClock(gym.Wrapper):
    """Remembers when each step ended."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.times: list[float] = []

    def step(self, action: Any) -> Any:
        result = self.env.step(action)
        self.times.append(time.perf_counter())
        return result


def sb3_learning(env_id: str, steps: int) -> float:
    """One SB3 DQN collecting while it learns: steps per second after its learning_starts."""
    env = StepClock(gym.make(env_id))
    model = DQN("MlpPolicy", env, seed=0, device="cpu", **THESIS_DQN_HYPERPARAMS)
    collect_dataset(model, LEARNING_STARTS + steps, learn=True, seed=0)
    return steps / (env.times[-1] - env.times[LEARNING_STARTS - 1])


def fleet_learning(env_id: str, k: int, steps: int) -> float:
    """A fleet of k DQN members collecting while they learn: agent-steps per second after learning_starts."""
    fleet = Fleet("dqn", env_id, seeds=range(k), device="cpu")
    marks: dict[int, float] = {}
    step = fleet._online_step

    def timed_step(*args, **kwargs) -> None:
        step(*args, **kwargs)
        if fleet.num_timesteps in (LEARNING_STARTS, LEARNING_STARTS + steps):
            marks[fleet.num_timesteps] = time.perf_counter()

    fleet._online_step = timed_step  # type: ignore[method-assign]
    collect_datasets(fleet, LEARNING_STARTS + steps, learn=True)
    return k * steps / (marks[LEARNING_STARTS + steps] - marks[LEARNING_STARTS])


def sb3_acting(env_id: str, steps: int) -> float:
    """One SB3 model's greedy policy acting with random_action_prob 0.6: steps per second."""
    model = DQN("MlpPolicy", env_id, seed=0, device="cpu", **THESIS_DQN_HYPERPARAMS)
    start = time.perf_counter()
    collect_dataset(model, steps, random_action_prob=0.6, seed=0)
    return steps / (time.perf_counter() - start)


def fleet_acting(env_id: str, k: int, steps: int) -> float:
    """A fleet's k greedy policies acting with random_action_prob 0.6: agent-steps per second."""
    fleet = Fleet("dqn", env_id, seeds=range(k), device="cpu")
    start = time.perf_counter()
    collect_datasets(fleet, steps, random_action_prob=0.6)
    return k * steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--members", type=int, default=10)
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    contenders = {
        "SB3 collect_dataset(learn=True)": lambda: sb3_learning(args.env, args.steps),
        f"fleet K={args.members}, learning": lambda: fleet_learning(args.env, args.members, args.steps),
        "SB3 collect_dataset(random_action_prob=0.6)": lambda: sb3_acting(args.env, args.steps),
        f"fleet K={args.members}, acting": lambda: fleet_acting(args.env, args.members, args.steps),
    }
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    for _ in range(args.rounds):
        for name, run in contenders.items():
            rates[name].append(run())
            print(f"  {name}: {rates[name][-1]:,.0f} agent-steps/s (load average {os.getloadavg()[0]:.2f})", flush=True)
    medians = {name: statistics.median(values) for name, values in rates.items()}
    names = list(medians)
    print(f"\n{args.env}, {args.steps} steps, {args.rounds} round(s), {args.threads} torch thread(s)")
    print("| collection | agent-steps/s | vs SB3 |\n|---|---:|---:|")
    for i, name in enumerate(names):
        baseline = medians[names[i - i % 2]]
        print(f"| {name} | {medians[name]:,.0f} | {medians[name] / baseline:.1f}x |")


if __name__ == "__main__":
    main()
