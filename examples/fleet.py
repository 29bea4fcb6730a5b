"""A fleet: 10 seeds of DBRM trained in lockstep in one process, evaluated with the thesis's protocol.

    python examples/fleet.py [--env CartPole-v1] [--timesteps 30000] [--seeds 10] [--eval-episodes 100]

Each member is exactly ``DBRM`` with the thesis's settings and its own seed; the fleet computes them together.
Member 0 is then saved as an ordinary SB3 zip and loaded back with ``DBRM.load``.
"""

import argparse
import os

from sb3_dbrm import DBRM
from sb3_dbrm.fleet import Fleet, FleetEvaluation


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--timesteps", type=int, default=30_000)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--tensorboard-log", default="runs/fleet")
    args = parser.parse_args(argv)

    fleet = Fleet("dbrm", args.env, seeds=range(args.seeds), names=[f"DBRM_seed{seed}" for seed in range(args.seeds)])
    evaluation = FleetEvaluation(args.env, n_episodes=args.eval_episodes)
    fleet.learn(args.timesteps, evaluation=evaluation, tensorboard_log=args.tensorboard_log)
    for name, evaluations in zip(fleet.names, evaluation.evaluations, strict=True):
        timestep, result = evaluations[-1]
        print(f"{name} on {args.env} after {timestep} steps: return {result.mean:.1f} ± {result.returns.std():.1f}")
    path = fleet.save(os.path.join(args.tensorboard_log, "models"))[0]
    print(f"member 0 saved to {path}, loads as {type(DBRM.load(path)).__name__}")


if __name__ == "__main__":
    main()
