"""When DBRM's values go flat on Acrobot-v1, against when its first success comes: with and without a Q-head.

    python benchmarks/flat_solution.py [--seeds 0 ... 9] [--timesteps 60000] [--out results/thesis/flat_solution.csv]

The factor study found DBRM at the thesis settings ending at the flat solution Q ≈ -1/(1-γ) = -100 on Acrobot-v1
(q0 -96, action gap 0.04, 2.5 successful episodes per seed in 60k steps), and every variant with a Q-head piece
(the dueling split alone, or the 256-unit ReLU layer alone) ending off it with hundreds of successes. The end
state cannot say which comes first. This script trains, as fleets of 10 seeds at the thesis settings, DBRM with no
head, with the dueling split alone, with the 256-unit layer alone, and DQN, and records over training the mean Q
of the sampled batches (``train/q_mean``, every 500 steps) and the successes so far (episodes that terminated).
Per seed it reports the first step at which the batches' mean Q is below ``FLAT`` (within 10 of the flat -100),
and the step of its first success (``OUT_summary.csv``, printed); ``OUT`` holds both time courses, and ``--plot``
draws them (``OUT`` with ``.png``).
"""

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from torch import nn

from sb3_dbrm.fleet import Fleet

ENV = "Acrobot-v1"
FLAT = -90.0  # within 10 of -1/(1-γ) = -100
EARLY = 10_000  # steps by which DQN has found the goal on every seed
LOG_INTERVAL = 500
TRUNK = dict(net_arch=[64, 64], activation_fn=nn.Tanh)
VARIANTS = {
    "DBRM, no head": ("dbrm", dict(policy_kwargs=TRUNK)),
    "DBRM, dueling split": ("dbrm", dict(policy_kwargs=dict(**TRUNK, dueling=True, head_net_arch=[], head_init="glorot"))),
    "DBRM, 256-unit layer": (
        "dbrm",
        dict(policy_kwargs=dict(**TRUNK, dueling=False, head_net_arch=[256], head_activation_fn=nn.ReLU, head_init="glorot")),
    ),
    "DQN": ("dqn", dict(policy_kwargs=TRUNK)),
    # what of the 256-unit layer protects: an extra layer (depth) or more units (width)
    "DBRM, 64-unit layer": (
        "dbrm",
        dict(policy_kwargs=dict(**TRUNK, dueling=False, head_net_arch=[64], head_activation_fn=nn.ReLU, head_init="glorot")),
    ),
    "DBRM, 256-256 trunk": ("dbrm", dict(policy_kwargs=dict(net_arch=[256, 256], activation_fn=nn.Tanh))),
}
DEFAULT_VARIANTS = ["DBRM, no head", "DBRM, dueling split", "DBRM, 256-unit layer", "DQN"]


def timeline(variant: str, seeds: list[int], timesteps: int) -> pd.DataFrame:
    """Train one variant as a fleet; its members' batch mean Q and successes so far, every ``LOG_INTERVAL`` steps."""
    algo, kwargs = VARIANTS[variant]
    fleet = Fleet(algo, ENV, seeds=seeds, device="cpu", **kwargs)
    start = time.perf_counter()
    fleet.learn(timesteps, log_interval=LOG_INTERVAL)
    seconds = time.perf_counter() - start
    rows = []
    for member, seed in enumerate(seeds):
        frame = fleet.logs.frame(member)
        q_mean = frame[frame["tag"] == "train/q_mean"]
        successes = np.asarray(fleet.terminations[member])
        for step, value in zip(q_mean["step"], q_mean["value"], strict=True):
            rows.append((variant, seed, int(step), float(value), int((successes <= step).sum())))
    print(f"{variant}: {len(seeds)} seeds x {timesteps} steps in {seconds / 60:.1f} min", flush=True)
    return pd.DataFrame(rows, columns=["variant", "seed", "step", "q_mean", "successes"])


def _seed_events(rows: pd.DataFrame) -> dict[str, float]:
    """One seed's first flat step, first success, first step off the flat solution after it, and final state."""
    below = rows[rows["q_mean"] < FLAT]
    flat = below["step"].min() if len(below) else np.nan
    left = rows[(rows["step"] > flat) & (rows["q_mean"] >= FLAT)] if len(below) else rows.iloc[:0]
    succeeded = rows[rows["successes"] > 0]
    final = rows[rows["step"] == rows["step"].max()].iloc[0]
    return {
        "flat": flat,
        "first_success": succeeded["step"].min() if len(succeeded) else np.nan,
        "left_flat": left["step"].min() if len(left) else np.nan,
        "early_successes": rows[rows["step"] <= EARLY]["successes"].max(),
        "final_q": final["q_mean"],
        "final_successes": final["successes"],
    }


def summary(frame: pd.DataFrame) -> pd.DataFrame:
    """Per variant: when its seeds go flat and succeed first, how many leave the flat solution, and where they end."""

    def median(values: np.ndarray) -> float:
        return float(np.nanmedian(values)) if np.isfinite(values).any() else np.nan

    rows = []
    for variant, group in frame.groupby("variant", sort=False):
        events = pd.DataFrame([_seed_events(seed_rows) for _, seed_rows in group.groupby("seed")])
        flat, first, left = (events[key].to_numpy(dtype=float) for key in ("flat", "first_success", "left_flat"))
        gone = np.isfinite(flat)
        rows.append(
            {
                "variant": variant,
                "seeds": len(events),
                "seeds gone flat": int(gone.sum()),
                "median first flat step": median(flat),
                "seeds with a success": int(np.isfinite(first).sum()),
                f"seeds with a success by step {EARLY}": int((events["early_successes"] > 0).sum()),
                "median first success step": median(first),
                "seeds flat before any success": int(np.sum(np.where(gone, flat, np.inf) < np.nan_to_num(first, nan=np.inf))),
                "flat seeds that left it": int(np.isfinite(left).sum()),
                "median step of leaving": median(left),
                "flat seeds flat at the end": int((gone & (events["final_q"] < FLAT)).sum()),
                "final batch mean Q (median)": float(events["final_q"].median()),
                "final successes (median)": float(events["final_successes"].median()),
            }
        )
    return pd.DataFrame(rows)


def plot(frame: pd.DataFrame, path: Path) -> None:
    """Mean Q of the batches and successes so far against steps, one thin line per seed, one colour per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for colour, (variant, group) in zip(colours, frame.groupby("variant", sort=False), strict=False):
        for i, (_, seed_rows) in enumerate(group.groupby("seed")):
            label = variant if i == 0 else None
            axes[0].plot(seed_rows["step"], seed_rows["q_mean"], color=colour, alpha=0.5, lw=0.8, label=label)
            axes[1].plot(seed_rows["step"], seed_rows["successes"], color=colour, alpha=0.5, lw=0.8, label=label)
    axes[0].axhline(-100, color="grey", ls="--", lw=0.8)
    axes[0].set(xlabel="steps", ylabel="mean Q of the sampled batches", title=f"{ENV}: the flat solution is -100")
    axes[1].set(xlabel="steps", ylabel="successful episodes so far", title="successes (terminations) in training")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--timesteps", type=int, default=60_000)
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=DEFAULT_VARIANTS)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/flat_solution.csv"))
    parser.add_argument("--plot", action="store_true", help="also draw the time courses next to the CSV (.png)")
    parser.add_argument("--from-csv", action="store_true", help="train nothing: summarize (and plot) the CSV at --out")
    args = parser.parse_args(argv)
    if args.from_csv:
        frame = pd.read_csv(args.out)
    else:
        th.set_num_threads(1)
        frames = [timeline(variant, args.seeds, args.timesteps) for variant in args.variants]
        frame = pd.concat(frames, ignore_index=True)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        frame.to_csv(args.out, index=False)
    table = summary(frame)
    table.to_csv(args.out.with_name(f"{args.out.stem}_summary.csv"), index=False)
    print(table.to_string(index=False))
    if args.plot:
        plot(frame, args.out.with_suffix(".png"))


if __name__ == "__main__":
    main()
