"""Plot the CSVs of ``benchmarks/returns.py``: final return and successful episodes per variant, one point per seed.

    python benchmarks/plot_returns.py benchmarks/results/returns.csv benchmarks/results/factors.csv \
        --out benchmarks/results/factors.png
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd

PANELS = (("mean_return", "final return (ε = 0.02, 100 episodes)"), ("terminations", "terminated episodes in training"))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", nargs="+", type=Path)
    parser.add_argument("--envs", nargs="+", default=["Acrobot-v1", "MountainCar-v0"])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/factors.png"))
    args = parser.parse_args(argv)

    frame = pd.concat([pd.read_csv(path) for path in args.csv], ignore_index=True)
    frame = frame[frame["env"].isin(args.envs)]
    algos = list(dict.fromkeys(frame["algo"]))
    fig, axes = plt.subplots(len(PANELS), len(args.envs), figsize=(4.5 * len(args.envs), 6), squeeze=False)
    for col, env in enumerate(args.envs):
        for row, (column, label) in enumerate(PANELS):
            ax = axes[row][col]
            for x, algo in enumerate(algos):
                values = frame[(frame["env"] == env) & (frame["algo"] == algo)][column]
                ax.scatter([x] * len(values), values, color="tab:blue", alpha=0.7)
                if len(values):
                    ax.hlines(values.mean(), x - 0.3, x + 0.3, color="black")
            ax.set_xticks(range(len(algos)), algos, rotation=30, fontsize=8)
            ax.set_ylabel(label, fontsize=9)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(env)
    fig.suptitle("DBRM and DQN at the thesis settings, 100k steps: one point per seed, bar = mean")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
