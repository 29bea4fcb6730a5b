"""Training throughput of DBRM, PNormDBRM and SB3's DQN at the thesis settings, measured in one run.

    python benchmarks/throughput.py [--env CartPole-v1] [--rounds 5] [--steps 3000] [--threads 1]

Each model first collects its ``learning_starts`` transitions, then the models take turns (round
robin, ``--rounds`` times) learning ``--steps`` environment steps each, so a slow patch of the
machine hits every algorithm alike. Reported: environment steps per second (median over rounds,
with the min-max range) and the ratio to DQN. "DQN + fused Adam" is DQN given the optimizer
implementation that DBRM's policy uses by default, to show how much of the gap that accounts for.
"""

import argparse
import statistics
import time

import torch as th
from stable_baselines3 import DQN

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS

# Thesis Section 4.1: MLP 64-64 tanh, Adam 5e-4, batch 32, buffer 50 000, train every step
FUSED_ADAM = dict(THESIS_HYPERPARAMS["policy_kwargs"], optimizer_kwargs=dict(fused=True))


def build(env_id: str, device: str, seed: int) -> dict[str, DQN]:
    common = dict(device=device, seed=seed)
    return {
        "DQN": DQN("MlpPolicy", env_id, **THESIS_DQN_HYPERPARAMS, **common),
        "DQN + fused Adam": DQN("MlpPolicy", env_id, **dict(THESIS_DQN_HYPERPARAMS, policy_kwargs=FUSED_ADAM), **common),
        "DBRM": DBRM("MlpPolicy", env_id, **THESIS_HYPERPARAMS, **common),
        "PNormDBRM (p=10)": PNormDBRM("MlpPolicy", env_id, p=10, **THESIS_HYPERPARAMS, **common),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3_000, help="environment steps per model per round")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.threads > 0:
        th.set_num_threads(args.threads)

    models = build(args.env, args.device, args.seed)
    for model in models.values():
        model.learn(THESIS_HYPERPARAMS["learning_starts"])  # fill the buffer up to where learning starts
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            rates[name].append(args.steps / (time.perf_counter() - start))

    base = statistics.median(rates["DQN"])
    print(f"{args.env}, {args.device}, torch threads {th.get_num_threads()}, {args.rounds} rounds x {args.steps} steps")
    print(f"| {'algorithm':<18} | {'env steps/s (median)':>20} | {'min - max':>13} | {'vs DQN':>6} |")
    print(f"|{'-' * 20}|{'-' * 22}:|{'-' * 15}:|{'-' * 7}:|")
    for name, values in rates.items():
        median = statistics.median(values)
        spread = f"{min(values):.0f} - {max(values):.0f}"
        print(f"| {name:<18} | {median:>20.0f} | {spread:>13} | {median / base:>5.2f}x |")


if __name__ == "__main__":
    main()
