"""
Benchmark: wall-clock time of a small sweep at 1 and 2 workers.

The grid: DQN and DBRM on CartPole-v1, 4 seeds (8 runs) of ``--timesteps`` steps each, evaluated 3 times
over 20 episodes. Each worker count runs the same grid into a fresh folder. With 2 workers the runs go to
a process pool, whose workers start and import torch once, inside the wall-clock time. "run time" sums the
runs' own times; run time / wall-clock is the parallelism actually obtained::

    python benchmarks/sweep.py [--timesteps 4000] [--workers 1 2]
"""

import argparse
import tempfile
import time

from sb3_dbrm.experiments import parse_spec, run_sweep


def grid(timesteps: int) -> dict:
    return {
        "name": "benchmark",
        "n_timesteps": timesteps,
        "n_evals": 3,
        "eval_episodes": 20,
        "grid": {"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "seed": [0, 1, 2, 3]},
        "hyperparams": {
            "dqn": {"learning_starts": 500, "target_update_interval": 500, "train_freq": 1, "buffer_size": 10_000},
            "dbrm": {"learning_starts": 500, "buffer_size": 10_000},
        },
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=4_000)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args(argv)

    spec = parse_spec(grid(args.timesteps))
    print(f"{len(spec.runs)} runs of {args.timesteps} steps (CartPole-v1, dqn and dbrm, 4 seeds)")
    print("| workers | wall-clock (s) | run time (s) | parallelism | runs / min | speed-up |")
    print("|---------|----------------|--------------|-------------|------------|----------|")
    baseline = None
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            report = run_sweep(spec, out, workers=workers, progress=False)
            seconds = time.perf_counter() - start
        assert not report.failed, report.failed
        baseline = baseline or seconds
        run_time = sum(outcome.seconds for outcome in report.outcomes)
        print(
            f"| {workers:>7} | {seconds:>14.1f} | {run_time:>12.1f} | {run_time / seconds:>11.2f} "
            f"| {60 * len(spec.runs) / seconds:>10.1f} | {baseline / seconds:>7.2f}x |"
        )


if __name__ == "__main__":
    main()
