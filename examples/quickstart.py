"""Quick start: DBRM at its defaults on Acrobot-v1, with TensorBoard logs, then its greedy return.

python examples/quickstart.py [--env Acrobot-v1] [--timesteps 100000] [--tensorboard-log runs/] [--seed 0] [--thesis]
tensorboard --logdir runs/

The class defaults are the defaults study's winner (docs/defaults.md: the thesis's training settings with a dueling
head, deepq's ε schedule and minibatches of 128; still DBRM). ``--thesis`` runs the thesis's own settings
(``THESIS_HYPERPARAMS``), at which DBRM seldom learns Acrobot-v1.

The evaluation: 20 greedy episodes (SB3's ``evaluate_policy``) on an env apart from the training one, seeded with
10 000 + the training seed.
"""

import argparse

import gymnasium as gym
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_dbrm import DBRM
from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS

# what each env's returns mean: random play, and the bar of a learned policy (docs/defaults.md)
SCALE = {
    "Acrobot-v1": "random play: -500; learned: -150 or more",
    "CartPole-v1": "random play: 22; solved: 475 or more",
    "MountainCar-v0": "random play: -200; learned: -150 or more",
}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Acrobot-v1")
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--tensorboard-log", default="runs/")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--thesis", action="store_true", help="the thesis's settings instead of the class defaults")
    args = parser.parse_args(argv)

    # the class defaults: the thesis's training settings, a dueling head on its 64-64 tanh network, ε 1.0 → 0.02 over
    # the first 10% of the run, minibatches of 128
    settings = THESIS_HYPERPARAMS if args.thesis else {}
    model = DBRM("MlpPolicy", args.env, tensorboard_log=args.tensorboard_log, seed=args.seed, verbose=0, **settings)
    model.learn(args.timesteps, progress_bar=False)
    # a separate env, seeded apart from the training one; greedy actions (SB3's evaluate_policy: no extras needed)
    eval_env = Monitor(gym.make(args.env))
    eval_env.reset(seed=10_000 + args.seed)
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    scale = SCALE.get(args.env, "")
    print(
        f"DBRM on {args.env} after {args.timesteps} steps: greedy return {mean_return:.1f} ± {std_return:.1f} "
        f"over {args.eval_episodes} episodes" + (f" ({scale})" if scale else "")
    )
    name = "the thesis's (THESIS_HYPERPARAMS)" if args.thesis else "the class defaults (the defaults study's winner)"
    print(f"settings: {name}")
    print(f"TensorBoard logs in {model.logger.dir} (tensorboard --logdir {args.tensorboard_log})")


if __name__ == "__main__":
    main()
