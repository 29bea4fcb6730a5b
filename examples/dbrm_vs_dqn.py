"""DBRM and SB3's DQN on one environment at the thesis settings, logged side by side in TensorBoard.

    python examples/dbrm_vs_dqn.py [--env Acrobot-v1] [--timesteps 100000] [--tensorboard-log runs/compare]
    tensorboard --logdir runs/compare

Both runs log ``train/loss``, ``train/bellman_residual`` (mean δ² with the online network on both
sides, one definition for both), ``train/q_mean`` and ``train/n_updates``: DQN through
:class:`sb3_dbrm.callbacks.BellmanResidualCallback`, DBRM by itself (thesis Fig. 4.1, bottom row).
"""

import argparse

from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_dbrm import DBRM
from sb3_dbrm.callbacks import BellmanResidualCallback
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Acrobot-v1")
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--tensorboard-log", default="runs/compare")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    args = parser.parse_args(argv)

    models = {
        "DQN": DQN("MlpPolicy", args.env, **THESIS_DQN_HYPERPARAMS),
        "DBRM": DBRM("MlpPolicy", args.env, **THESIS_HYPERPARAMS),
    }
    for name, model in models.items():
        model.tensorboard_log = args.tensorboard_log
        model.set_random_seed(args.seed)
        callback = BellmanResidualCallback() if name == "DQN" else None
        model.learn(args.timesteps, callback=callback, tb_log_name=f"{name}_{args.env}")
        # ε = 0.02 (the end of the schedule) as in the thesis's evaluation
        mean_return, std_return = evaluate_policy(model, model.get_env(), args.eval_episodes, deterministic=False)
        print(f"{name:>4} on {args.env}: return {mean_return:.1f} ± {std_return:.1f} over {args.eval_episodes} episodes")
    print(f"TensorBoard: tensorboard --logdir {args.tensorboard_log}")


if __name__ == "__main__":
    main()
