"""PNormDBRM: DBRM with the objective mean |δ|^p (thesis Eq. 4.1), for p = 2, 6 and 10.

    python examples/pnorm_dbrm.py [--env CartPole-v1] [--timesteps 50000] [--ps 2 6 10]

p = 2 is DBRM itself; larger p weighs the worst-fitted transitions more, which the thesis found
to resist distribution mismatch off-policy (Section 4.3.2), at the price of slower optimization.
"""

import argparse

from stable_baselines3.common.evaluation import evaluate_policy

from sb3_dbrm import PNormDBRM


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--ps", type=float, nargs="+", default=[2.0, 6.0, 10.0])
    parser.add_argument("--tensorboard-log", default="runs/pnorm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    args = parser.parse_args(argv)

    for p in args.ps:
        model = PNormDBRM("MlpPolicy", args.env, p=p, tensorboard_log=args.tensorboard_log, seed=args.seed)
        model.learn(args.timesteps, tb_log_name=f"PNormDBRM_p{p:g}")
        mean_return, std_return = evaluate_policy(model, model.get_env(), args.eval_episodes, deterministic=False)
        print(f"p = {p:g}: return {mean_return:.1f} ± {std_return:.1f} over {args.eval_episodes} episodes")


if __name__ == "__main__":
    main()
