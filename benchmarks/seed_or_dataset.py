"""Does the seed or the dataset decide which p-norm DBRM runs fail Acrobot-v1 off-policy? Swap the datasets.

    python benchmarks/seed_or_dataset.py [--datasets results/thesis/runs/datasets] [--pairs 0:1 2:4 3:5 7:6 9:8]
        [--p 2] [--gradient-steps 1000000] [--eval-every 250000] [--out results/thesis/seed_or_dataset.csv]
        [--checkpoint-dir DIR]
    python benchmarks/seed_or_dataset.py --common 0 1 [--seeds 0 ... 9] --outcomes results/thesis/seed_or_dataset.csv
        --out results/thesis/seed_or_dataset_common.csv

In the thesis profile's p-norm study (``reproduce pnorm --profile thesis``) every seed has its own exploration
buffer (its DQN collector, trained 1.875M steps, acting 60% at random for 2.5M transitions), and p = 2, 6 and 10
all train on it from the same initialization (the seed's): five seeds fail at every p and five learn at every p.
A seed fixes two things, the network's initialization with its minibatch stream, and the dataset; this script
takes them apart. Each pair ``a:b`` (a seed that failed, a seed that learned) trains seed a's initialization on
seed b's dataset and seed b's on seed a's, beside every seed of the pairs on its own dataset (the control: it
should repeat the study's outcome), one fleet, PNormDBRM at the thesis settings with the given p, evaluated by the
thesis's protocol every 250 000 steps. It prints, per run, the final return and whether it is below ``FAILS``,
and Fisher's exact test of the swapped runs' outcomes against the outcome of the dataset's seed and against that
of the initialization's seed. It needs the study's datasets, which live under the thesis run's folder, not in a
clone. With ``--checkpoint-dir`` it checkpoints at each evaluation and resumes from there.

``--common D ...`` trains instead every initialization of ``--seeds`` on each of the datasets of seeds D: if the
dataset decided, every run on one dataset would end as that dataset's own seed did; if the initialization did,
every initialization would end as on its own dataset. The own-dataset outcomes of seeds that have no run here come
from ``--outcomes``, a CSV this script wrote (its runs on their own datasets).
"""

import argparse
import json
from operator import itemgetter
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from scipy.stats import fisher_exact

from sb3_dbrm.common.diagnostics import value_calibration
from sb3_dbrm.experiments.runs import make_env
from sb3_dbrm.experiments.storage import atomic_write_bytes
from sb3_dbrm.fleet import Fleet, FleetEvaluation
from sb3_dbrm.offline.dataset import TransitionDataset
from sb3_dbrm.reports.sections import BREAKDOWN

ENV = "Acrobot-v1"
FAILS = BREAKDOWN[ENV]  # the report's "fails" line
EVAL_EVERY = 250_000  # the study's evaluation interval (2.5M steps, 11 evaluations)


def study_dataset(root: Path, seed: int, env: str = ENV) -> Path:
    """The p-norm study's exploration buffer of one seed: a trained collector's, acting partly at random."""
    found = [
        config_file.parent / "dataset.npz"
        for config_file in sorted(root.glob("*/config.json"))
        if (config_file.parent / "dataset.npz").exists()
        and itemgetter("env_id", "seed", "policy")(json.loads(config_file.read_text())) == (env, seed, "trained")
    ]
    if len(found) != 1:
        raise SystemExit(f"expected one finished exploration buffer of {env} seed {seed} under {root}, found {len(found)}")
    return found[0]


def parse_pairs(pairs: list[str]) -> list[tuple[int, int]]:
    """``["0:1", ...]`` as ``[(0, 1), ...]``, each seed in one pair at most."""
    parsed = []
    for pair in pairs:
        try:
            a, b = (int(part) for part in pair.split(":"))
        except ValueError:
            raise SystemExit(f"--pairs: {pair!r} is not SEED:SEED") from None
        parsed.append((a, b))
    seeds = [seed for pair in parsed for seed in pair]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"--pairs: each seed in one pair at most (got {pairs})")
    return parsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=Path, default=Path("results/thesis/runs/datasets"))
    parser.add_argument("--pairs", nargs="+", default=["0:1", "2:4", "3:5", "7:6", "9:8"])
    parser.add_argument("--common", type=int, nargs="+", default=None, help="train every seed on these seeds' datasets")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)), help="the initializations of --common")
    parser.add_argument(
        "--outcomes", type=Path, default=None, help="a CSV of this script whose own-dataset runs say each seed's outcome"
    )
    parser.add_argument("--p", type=float, default=2.0)
    parser.add_argument("--gradient-steps", type=int, default=1_000_000)
    parser.add_argument("--eval-every", type=int, default=EVAL_EVERY)
    parser.add_argument("--out", type=Path, default=Path("results/thesis/seed_or_dataset.csv"))
    parser.add_argument("--checkpoint-dir", type=Path, default=None, help="resume from the checkpoint kept there")
    args = parser.parse_args()
    if args.eval_every < 1 or args.gradient_steps < args.eval_every or args.gradient_steps % args.eval_every:
        raise SystemExit(
            f"--gradient-steps must be a positive multiple of --eval-every {args.eval_every} (got {args.gradient_steps})"
        )
    if args.common is None:
        pairs = parse_pairs(args.pairs)
        own = [seed for pair in pairs for seed in pair]
        # members: every seed on its own dataset, then each seed on its partner's
        partner = {a: b for a, b in pairs} | {b: a for a, b in pairs}
        members = [(seed, seed) for seed in own] + [(seed, partner[seed]) for seed in own]
    else:
        # every initialization on each common dataset
        members = [(init, data) for data in args.common for init in args.seeds]
    used = sorted({seed for member in members for seed in member})
    datasets = {data: TransitionDataset.load(study_dataset(args.datasets, data)) for data in sorted({d for _, d in members})}
    th.set_num_threads(1)  # one core, as the reproduction's tasks
    fleet = Fleet("pnorm_dbrm", ENV, seeds=[init for init, _ in members], device="cpu", p=args.p)
    evaluation = FleetEvaluation(ENV, n_evals=args.gradient_steps // args.eval_every + 1)
    fleet.learn_offline(
        [datasets[data] for _, data in members],
        args.gradient_steps,
        evaluation=evaluation,
        checkpoint_dir=args.checkpoint_dir,
        checkpoint_interval=args.eval_every,
    )
    minutes = fleet.elapsed_seconds / 60
    rows = []
    for k, (init, data) in enumerate(members):
        calibration = value_calibration(fleet.member(k), make_env(ENV), n_episodes=10, seed=10_000 * init)
        for step, result in evaluation.evaluations[k]:
            rows.append(
                dict(init_seed=init, dataset_seed=data, swapped=init != data, p=args.p, timestep=step,
                     mc_return=result.mean, q0=calibration.q0, mc0=calibration.mc0)
            )  # fmt: skip
    frame = pd.DataFrame(rows)
    atomic_write_bytes(args.out, frame.to_csv(index=False).encode())
    final = frame[frame["timestep"] == frame["timestep"].max()].copy()
    final["fails"] = final["mc_return"] < FAILS
    print(f"{len(members)} runs of {args.gradient_steps} gradient steps, p = {args.p:g}, in {minutes:.1f} min")
    print(final[["init_seed", "dataset_seed", "mc_return", "q0", "mc0", "fails"]].to_string(index=False))
    own = final[~final["swapped"]]
    if args.outcomes is not None:
        earlier = pd.read_csv(args.outcomes)
        earlier = earlier[(~earlier["swapped"]) & (earlier["timestep"] == earlier["timestep"].max())]
        own = pd.concat([earlier[~earlier["init_seed"].isin(own["init_seed"])], own])
    own_fails = (own.set_index("init_seed")["mc_return"] < FAILS).to_dict()
    missing = sorted(set(used) - set(own_fails))
    if missing:
        raise SystemExit(f"no own-dataset outcome of seeds {missing}: give --outcomes with their runs")
    swapped = final[final["swapped"]]
    for name, column in (("the dataset's seed", "dataset_seed"), ("the initialization's seed", "init_seed")):
        predicted = swapped[column].map(own_fails).to_numpy(dtype=bool)  # the outcome it predicts
        fails = swapped["fails"].to_numpy(dtype=bool)
        table = [[int(np.sum(predicted & fails)), int(np.sum(predicted & ~fails))],
                 [int(np.sum(~predicted & fails)), int(np.sum(~predicted & ~fails))]]  # fmt: skip
        agree = int(np.sum(predicted == fails))
        print(
            f"swapped runs whose outcome is that of {name} on its own dataset: {agree} of {len(swapped)}; "
            f"Fisher's exact test (two-sided) p = {fisher_exact(table)[1]:.4g}"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
