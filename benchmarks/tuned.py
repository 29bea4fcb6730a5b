"""Tuned DBRM (``hyperparams/dbrm_tuned.yml``) against rl-zoo3's tuned DQN (rl-zoo3's ``dqn.yml``), measured alike.

    python benchmarks/tuned.py [--envs CartPole-v1 Acrobot-v1 MountainCar-v0] [--seeds 0 1 2 3 4]
                               [--algos dqn dbrm] [--workers 2] [--out benchmarks/results/tuned.csv]

Each run is the zoo command itself, ``python -m sb3_dbrm.zoo train --algo dqn --env ENV --seed S`` (rl-zoo3's
own tuned file and budget: 50k, 100k and 120k steps) or ``--algo dbrm -conf hyperparams/dbrm_tuned.yml`` (the
same budgets). Its saved final model then plays 100 episodes from seeded initial states twice: greedily
(ε = 0, as rl-zoo3's benchmark evaluates its deterministic policies) and with the thesis's ε = 0.02.
The table gives the mean over seeds with the standard deviation and a 95% bootstrap CI over seeds, beside
rl-zoo3's published DQN score. Finished runs are kept in ``--out`` and skipped when the command is rerun.
"""

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import pandas as pd
from rl_zoo3 import ALGOS

import sb3_dbrm.zoo  # noqa: F401  (registers dbrm in rl-zoo3's ALGOS)
from sb3_dbrm.common.evaluation import bootstrap_ci, evaluate_protocol
from sb3_dbrm.zoo import hyperparams_path

# rl-zoo3's benchmark (benchmark.md): tuned DQN, final mean return, and its training budget
ZOO_DQN_SCORE = {"CartPole-v1": 500.0, "Acrobot-v1": -76.6, "MountainCar-v0": -100.8}
TUNED_FILE = hyperparams_path("dbrm_tuned")
FIELDS = ["algo", "env", "seed", "greedy_return", "eps002_return", "train_seconds"]


def run(algo: str, env_id: str, seed: int, timesteps: int | None = None) -> dict[str, object]:
    """Train one agent with the zoo command (``timesteps``: override the file's budget) and evaluate it."""
    with tempfile.TemporaryDirectory() as folder:
        command = [sys.executable, "-m", "sb3_dbrm.zoo", "train", "--algo", algo, "--env", env_id, "--seed", str(seed)]
        command += ["-f", folder, "--eval-freq", "-1", "--num-threads", "1", "--log-interval", "-1"]
        if algo == "dbrm":
            command += ["-conf", str(TUNED_FILE)]
        if timesteps is not None:
            command += ["-n", str(timesteps)]
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        seconds = time.perf_counter() - start
        (path,) = Path(folder, algo).glob(f"{env_id}_*/{env_id}.zip")
        model = ALGOS[algo].load(path, device="cpu")
    returns = {
        name: evaluate_protocol(model, env_id, n_episodes=100, epsilon=epsilon, seed=10_000 + seed).mean
        for name, epsilon in (("greedy_return", 0.0), ("eps002_return", 0.02))
    }
    return dict(algo=algo, env=env_id, seed=seed, **returns, train_seconds=round(seconds, 1))


def table(frame: pd.DataFrame) -> str:
    """Markdown table: mean ± std over seeds, [95% bootstrap CI], the seeds' returns, rl-zoo3's DQN score."""
    lines = [
        "| env | algo | seeds | greedy return, mean ± std [95% CI] | per seed | ε = 0.02 return | rl-zoo3 DQN |",
        "|---|---|---:|---|---|---|---:|",
    ]
    order = {env_id: index for index, env_id in enumerate(ZOO_DQN_SCORE)}
    frame = frame.assign(order=frame["env"].map(order)).sort_values(["order", "algo", "seed"], ascending=[True, False, True])
    for (env_id, algo), rows in frame.groupby(["env", "algo"], sort=False):
        greedy, eps = rows["greedy_return"].to_numpy(), rows["eps002_return"].to_numpy()
        low, high = bootstrap_ci(greedy, seed=0) if len(greedy) > 1 else (greedy[0], greedy[0])
        lines.append(
            f"| {env_id} | {algo} | {len(greedy)} | {greedy.mean():.1f} ± {greedy.std(ddof=1) if len(greedy) > 1 else 0:.1f}"
            f" [{low:.1f}, {high:.1f}] | {', '.join(f'{value:.0f}' for value in greedy)}"
            f" | {eps.mean():.1f} ± {eps.std(ddof=1) if len(eps) > 1 else 0:.1f} | {ZOO_DQN_SCORE.get(env_id, np.nan)} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ZOO_DQN_SCORE))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--algos", nargs="+", choices=["dqn", "dbrm"], default=["dqn", "dbrm"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--timesteps", type=int, default=None, help="override the files' budgets (smoke tests)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/tuned.csv"))
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1 (got {args.workers})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = pd.read_csv(args.out) if args.out.exists() else pd.DataFrame(columns=FIELDS)
    finished = set(zip(done["algo"], done["env"], done["seed"], strict=True))
    todo = [
        (algo, env_id, seed)
        for env_id in args.envs
        for algo in args.algos
        for seed in args.seeds
        if (algo, env_id, seed) not in finished
    ]
    new_file = not args.out.exists()
    with ProcessPoolExecutor(args.workers) as pool, open(args.out, "a", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        if new_file:
            writer.writeheader()
        futures = [pool.submit(run, *job, args.timesteps) for job in todo]
        for future in as_completed(futures):
            row = future.result()
            writer.writerow(row)
            file.flush()
            print(", ".join(f"{key}={value}" for key, value in row.items()), flush=True)
    frame = pd.read_csv(args.out)
    frame = frame[frame["env"].isin(args.envs) & frame["algo"].isin(args.algos)]
    print(table(frame))


if __name__ == "__main__":
    main()
