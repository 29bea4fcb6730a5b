"""Final returns of DBRM and SB3's DQN at the thesis settings, side by side, with value diagnostics.

    python benchmarks/returns.py [--envs CartPole-v1 Acrobot-v1 MountainCar-v0] [--seeds 0 1 2]
                                 [--timesteps 100000] [--workers 2] [--out benchmarks/results/returns.csv]

Each (algorithm, env, seed) trains for ``--timesteps`` steps, then its ε = 0.02 greedy policy
(the thesis's evaluation ε, also the end of its exploration schedule) plays 100 episodes from
seeded initial states. Besides the undiscounted return, each run reports what tells a working
value function from a flat one (the failure mode seen with DBRM on Acrobot-v1 and MountainCar-v0):

- ``action_gap``: mean over the replay buffer of max_a Q(s, a) minus the second largest Q(s, a);
- ``q0`` and ``mc0``: mean max_a Q(s0, a) over the evaluation episodes' initial states, and their
  mean discounted Monte-Carlo return (γ = 0.99): a calibrated Q has q0 ≈ mc0;
- ``terminations``: episodes that ended by termination (not the time limit) during training:
  on Acrobot and MountainCar those are the successes, the only transitions without a -1 bootstrap
  (on CartPole they are the failures).

``--algos`` also takes ``dqn-tt`` and ``dbrm-tt``: the same algorithms with time-limit truncations
stored as terminal transitions (``handle_timeout_termination=False``), as 2019 Gym's ``done=True``
at the time limit made every library of the thesis's time do; and DBRM ablations: ``dbrm-noclip``
(no gradient clipping), ``dbrm-huber`` (Huber loss) and ``dbrm-semi`` (β = 0: the semi-gradient
update with no target network).
"""

import argparse
import csv
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import DQN

from sb3_dbrm import DBRM
from sb3_dbrm.callbacks import TerminationCounter
from sb3_dbrm.common.diagnostics import replay_action_gap, value_calibration
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS

# "-tt": time-limit truncations stored as terminal, as 2019 Gym's done=True made every library do
TIMEOUT_TERMINAL = dict(replay_buffer_kwargs=dict(handle_timeout_termination=False))
ALGOS = {
    "dqn": (DQN, dict(target_update_interval=500)),
    "dbrm": (DBRM, {}),
    "dqn-tt": (DQN, dict(target_update_interval=500, **TIMEOUT_TERMINAL)),
    "dbrm-tt": (DBRM, TIMEOUT_TERMINAL),
    # ablations of DBRM: no gradient clipping, Huber loss, the semi-gradient without a target network
    "dbrm-noclip": (DBRM, dict(max_grad_norm=float("inf"))),
    "dbrm-huber": (DBRM, dict(loss="huber")),
    "dbrm-semi": (DBRM, dict(residual_weight=0.0)),
}
FIELDS = ["algo", "env", "seed", "timesteps", "mean_return", "std_return"]
FIELDS += ["action_gap", "q0", "mc0", "terminations", "seconds"]


def evaluate(model: DQN, env_id: str, seed: int, n_episodes: int = 100) -> dict[str, float]:
    calibration = value_calibration(model, gym.make(env_id), n_episodes, epsilon=0.02, seed=10_000 * (seed + 1))
    returns = calibration.returns
    return dict(mean_return=returns.mean(), std_return=returns.std(), q0=calibration.q0, mc0=calibration.mc0)


def run(algo: str, env_id: str, seed: int, timesteps: int) -> dict[str, object]:
    th.set_num_threads(1)
    model_class, extra = ALGOS[algo]
    start = time.perf_counter()
    model = model_class("MlpPolicy", env_id, seed=seed, device="cpu", **THESIS_HYPERPARAMS, **extra)
    counter = TerminationCounter()
    model.learn(timesteps, callback=counter)
    result = dict(algo=algo, env=env_id, seed=seed, timesteps=timesteps, terminations=counter.terminations)
    result.update(evaluate(model, env_id, seed), action_gap=replay_action_gap(model))
    result["seconds"] = time.perf_counter() - start
    return result


def _fmt(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
    parser.add_argument("--algos", nargs="+", default=["dqn", "dbrm"], choices=list(ALGOS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/returns.csv"))
    args = parser.parse_args(argv)

    jobs = [(algo, env_id, seed) for env_id in args.envs for seed in args.seeds for algo in args.algos]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    with ProcessPoolExecutor(args.workers) as pool, open(args.out, "w", newline="") as file:
        writer = csv.DictWriter(file, FIELDS)
        writer.writeheader()
        futures = [pool.submit(run, algo, env_id, seed, args.timesteps) for algo, env_id, seed in jobs]
        for future in futures:
            row = future.result()
            rows.append(row)
            writer.writerow(row)
            file.flush()
            print(", ".join(f"{key}={_fmt(value)}" for key, value in row.items()))

    print("\n| env | algo | return (mean ± sd over seeds) | action gap | q0 | mc0 | terminations |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for env_id in args.envs:
        for algo in args.algos:
            group = [row for row in rows if row["env"] == env_id and row["algo"] == algo]
            returns = np.array([row["mean_return"] for row in group])
            cells = [f"{np.mean([row[key] for row in group]):.3g}" for key in ("action_gap", "q0", "mc0", "terminations")]
            spread = f"{returns.mean():.1f} ± {returns.std():.1f} ({len(group)} seeds)"
            print(f"| {env_id} | {algo} | {spread} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
