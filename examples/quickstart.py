"""Quick start: a short DBRM training on CartPole-v1 with TensorBoard logs, then its evaluation return.

python examples/quickstart.py [--timesteps 20000] [--tensorboard-log runs/]
tensorboard --logdir runs/
"""

import argparse

from stable_baselines3.common.evaluation import evaluate_policy

from sb3_dbrm import DBRM


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--tensorboard-log", default="runs/")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    args = parser.parse_args(argv)

    # The thesis's settings are DBRM's defaults: MLP 64-64 tanh, Adam 5e-4, batch 32, buffer 50 000, ε 0.1 → 0.02
    model = DBRM("MlpPolicy", args.env, tensorboard_log=args.tensorboard_log, seed=args.seed, verbose=0)
    model.learn(args.timesteps, progress_bar=False)
    mean_return, std_return = evaluate_policy(model, model.get_env(), n_eval_episodes=args.eval_episodes)
    print(f"DBRM on {args.env} after {args.timesteps} steps: evaluation return {mean_return:.1f} ± {std_return:.1f}")
    print(f"TensorBoard logs in {model.logger.dir} (tensorboard --logdir {args.tensorboard_log})")


if __name__ == "__main__":
    main()
