"""The scalars TensorBoard shows for one run, drawn to a PNG (the README's view of the quick start's run).

    python benchmarks/tensorboard_view.py runs/DBRM_1 --out docs/images/quickstart_tensorboard.png

Reads the run's event files with tbparse (what ``tensorboard --logdir runs/`` reads) and draws each scalar of
:data:`PANELS` against the environment step, unsmoothed, one panel each, as TensorBoard's Scalars tab lays them out.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from tbparse import SummaryReader

PANELS = (
    ("rollout/ep_rew_mean", "mean training episode return (last 100)"),
    ("rollout/exploration_rate", "ε of the ε-greedy policy"),
    ("train/loss", "loss: mean δ² over the updates since the last dump"),
    ("train/q_mean", "mean Q(s, a) over the batches"),
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run's TensorBoard folder, e.g. runs/DBRM_1")
    parser.add_argument("--out", type=Path, default=Path("docs/images/quickstart_tensorboard.png"))
    args = parser.parse_args(argv)
    if not args.run.is_dir():
        parser.error(f"{args.run}: no such folder")
    scalars = SummaryReader(str(args.run)).scalars
    if scalars.empty:
        parser.error(f"{args.run}: no TensorBoard scalars there")
    figure, axes = plt.subplots(1, len(PANELS), figsize=(4 * len(PANELS), 3.2))
    for axis, (tag, title) in zip(axes, PANELS, strict=True):
        rows = scalars[scalars["tag"] == tag]
        axis.plot(rows["step"], rows["value"], color="tab:orange", linewidth=1.2)
        axis.set_title(f"{tag}\n{title}", fontsize=8)
        axis.set_xlabel("environment step", fontsize=8)
        axis.tick_params(labelsize=7)
        axis.grid(alpha=0.3)
    figure.suptitle(f"TensorBoard scalars of {args.run.name}", fontsize=9)
    figure.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
