"""What the second sample costs: env steps with and without DoubleSampleWrapper, and DSBRM's training beside DBRM's.

    python benchmarks/double_sample.py [--envs CartPole-v1 Acrobot-v1 MountainCar-v0] [--steps 20000] [--rounds 5]

Env steps: each env (from ``gym.make``, inside ``RandomActionWrapper`` at noise 0.2) is stepped with random
actions bare, with the wrapper's state snapshot, and with its deep-copy fallback (forced by a wrapper whose step
state is not declared), taking turns ``--rounds`` times; reported in microseconds per step (median over rounds)
and as the extra cost per step over the bare env. Training: DBRM and DSBRM at the thesis settings on the noisy
env (train every step), taking turns, in env steps per second.
"""

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch as th

from sb3_dbrm import DBRM, DSBRM
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.wrappers import DoubleSampleWrapper, RandomActionWrapper


class Undeclared(gym.Wrapper):
    """A pass-through wrapper whose step state is not declared: DoubleSampleWrapper falls back to deep copies."""


def make(env_id: str, kind: str) -> gym.Env:
    env = RandomActionWrapper(gym.make(env_id), 0.2)
    if kind == "state snapshot":
        return DoubleSampleWrapper(env)
    if kind == "deep copy":
        return DoubleSampleWrapper(Undeclared(env))
    return env


def microseconds_per_step(env: gym.Env, n_steps: int, rng: np.random.Generator) -> float:
    actions = rng.integers(env.action_space.n, size=n_steps)
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return 1e6 * (time.perf_counter() - start) / n_steps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per measurement")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--train-steps", type=int, default=3_000, help="env steps per training round (0: skip)")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rng = np.random.default_rng(0)

    kinds = ("bare", "state snapshot", "deep copy")
    print(f"env steps, RandomActionWrapper(0.2), random actions, {args.rounds} rounds x {args.steps} steps")
    print("| env | bare, µs/step | state snapshot, µs/step (extra) | deep copy, µs/step (extra) |")
    print("|---|---:|---:|---:|")
    for env_id in args.envs:
        envs = {kind: make(env_id, kind) for kind in kinds}
        times: dict[str, list[float]] = {kind: [] for kind in kinds}
        for _ in range(args.rounds):
            for kind, env in envs.items():
                times[kind].append(microseconds_per_step(env, args.steps, rng))
        median = {kind: statistics.median(values) for kind, values in times.items()}
        cells = [f"{median['bare']:.1f}"] + [f"{median[k]:.1f} (+{median[k] - median['bare']:.1f})" for k in kinds[1:]]
        print(f"| {env_id} | " + " | ".join(cells) + " |")

    if args.train_steps > 0:
        env_id = args.envs[0]
        models = {
            name: cls("MlpPolicy", RandomActionWrapper(gym.make(env_id), 0.2), **THESIS_HYPERPARAMS, seed=0, device="cpu")
            for name, cls in (("DBRM", DBRM), ("DSBRM", DSBRM))
        }
        for model in models.values():
            model.learn(THESIS_HYPERPARAMS["learning_starts"])
        rates: dict[str, list[float]] = {name: [] for name in models}
        for _ in range(args.rounds):
            for name, model in models.items():
                start = time.perf_counter()
                model.learn(args.train_steps, reset_num_timesteps=False)
                rates[name].append(args.train_steps / (time.perf_counter() - start))
        print(f"\ntraining on {env_id} at noise 0.2, thesis settings, {args.rounds} rounds x {args.train_steps} steps")
        print("| algorithm | env steps/s (median) | min - max |")
        print("|---|---:|---:|")
        for name, values in rates.items():
            print(f"| {name} | {statistics.median(values):.0f} | {min(values):.0f} - {max(values):.0f} |")


if __name__ == "__main__":
    main()
