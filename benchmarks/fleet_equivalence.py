"""Statistical equivalence of the fleet engine: 10 seeds as one fleet against 10 separate SB3 runs.

    python benchmarks/fleet_equivalence.py [--envs CartPole-v1 Acrobot-v1] [--workers 2] [--out results/fleet]

Runs the shipped on-policy spec (thesis settings and run lengths: 30k steps on CartPole-v1, 60k on Acrobot-v1,
11 evaluations of 100 episodes) for DQN and DBRM, 10 seeds each, twice with the sweep runner: ``--engine sb3``
(one SB3 model per run) and ``--engine fleet`` (each algorithm × env a fleet of its 10 seeds). Both are
resumable (rerun the command). Writes ``equivalence.csv`` (final return of every run) and ``equivalence.md``:
per algorithm and env, the mean final return of each engine, the difference (fleet - sb3) with its 95%
bootstrap CI (10 000 resamples, each group resampled on its own), a two-sided permutation test of the
difference of means (exact over all 184 756 splits of the 20 runs), and the wall-clock time of each engine.
The runs already in ``equivalence.csv`` (committed; the run folders are not) are not trained again: a fresh
clone trains only the cells that are missing.

The two engines do not draw the same random numbers (the fleet gives each member its own minibatch and
ε-greedy streams; SB3 uses the global numpy generator), so runs with the same seed differ after the first
update: the comparison is of distributions, not of trajectories.
"""

import argparse
import itertools
import json
import math
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from sb3_dbrm.experiments import parse_spec, run_sweep
from sb3_dbrm.experiments.results import collect_results


def permutation_p_value(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of the difference of means, exact over every split of the pooled runs into the two sizes."""
    pooled = np.concatenate([a, b])
    observed = abs(a.mean() - b.mean())
    total = pooled.sum()
    count = extreme = 0
    for chosen in itertools.combinations(range(len(pooled)), len(a)):
        first = pooled[list(chosen)].sum()
        difference = abs(first / len(a) - (total - first) / len(b))
        extreme += difference >= observed - 1e-12
        count += 1
    return extreme / count


def bootstrap_difference(a: np.ndarray, b: np.ndarray, n_resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap CI of mean(a) - mean(b), each group resampled on its own."""
    rng = np.random.default_rng(seed)
    differences = rng.choice(a, (n_resamples, len(a))).mean(axis=1) - rng.choice(b, (n_resamples, len(b))).mean(axis=1)
    low, high = np.percentile(differences, [2.5, 97.5])
    return float(low), float(high)


def task_seconds(sweep_folder: Path) -> tuple[float, int]:
    """The sum of the wall clocks of a sweep's finished tasks (a fleet's runs share one task, counted once), and its runs."""
    seen, total, runs = set(), 0.0, 0
    for done in sweep_folder.glob("*/done.json"):
        marker = json.loads(done.read_text())
        runs += 1
        task = marker.get("fleet", done.parent.name)
        if task not in seen:
            seen.add(task)
            # a fleet's runs each record their share of its wall clock, and the whole under fleet_seconds
            total += marker.get("fleet_seconds", marker["seconds"])
    return total, runs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Acrobot-v1"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="results/fleet")
    parser.add_argument("--analyze-only", action="store_true", help="only tabulate the runs finished so far (n per cell)")
    args = parser.parse_args(argv)
    text = resources.files("sb3_dbrm.experiments").joinpath("specs/onpolicy.yml").read_text()
    raw = yaml.safe_load(text)
    raw.update(name="equivalence")
    raw["grid"].update(env=args.envs, seed=list(range(args.seeds)))
    raw["n_timesteps"] = {env: steps for env, steps in raw["n_timesteps"].items() if env in args.envs}
    spec = parse_spec(raw)
    out = Path(args.out)
    columns = ["engine", "algo", "env", "seed", "timestep", "mc_return", "q0", "mc0"]
    recorded = pd.read_csv(out / "equivalence.csv") if (out / "equivalence.csv").exists() else pd.DataFrame(columns=columns)
    known = {
        engine: set(zip(group["algo"], group["env"], group["seed"], strict=True))
        for engine, group in recorded.groupby("engine")
    }
    for engine in () if args.analyze_only else ("fleet", "sb3"):
        todo = [run for run in spec.runs if (run.algo, run.env_id, run.seed) not in known.get(engine, set())]
        report = run_sweep(replace(spec, runs=todo), out / "runs" / engine, workers=args.workers, engine=engine)
        if report.failed:
            raise SystemExit(f"{len(report.failed)} {engine} runs failed: {report.failed[0].error}")
    frames = []
    wanted = [run.run_id for run in spec.runs]
    for engine in ("fleet", "sb3"):
        frame = collect_results(out / "runs" / engine / "equivalence", wanted)  # the finished runs
        final = frame.loc[frame.groupby("run_id")["timestep"].idxmax()] if len(frame) else pd.DataFrame(columns=columns)
        trained = final.assign(engine=engine)[columns]
        keys = set(zip(trained["algo"], trained["env"], trained["seed"], strict=True))
        old = recorded[recorded["engine"] == engine]
        old = old[[key not in keys for key in zip(old["algo"], old["env"], old["seed"], strict=True)]]
        frames += [frame for frame in (old, trained) if len(frame)]
    table = pd.concat(frames, ignore_index=True).sort_values(["algo", "env", "engine", "seed"])
    table.to_csv(out / "equivalence.csv", index=False)

    lines = [
        "# Fleet engine against one SB3 model per run (thesis settings, on-policy)",
        "",
        f"`python benchmarks/fleet_equivalence.py --envs {' '.join(args.envs)} --workers {args.workers}`; "
        f"n seeds per engine and cell as listed (of {args.seeds}); final evaluation (100 episodes, ε = 0.02).",
        "",
        "| algo | env | n fleet | n sb3 | fleet mean | sb3 mean | difference (fleet - sb3) [95% CI] | permutation p |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (algo, env), group in table.groupby(["algo", "env"]):
        fleet = group.loc[group["engine"] == "fleet", "mc_return"].to_numpy()
        sb3 = group.loc[group["engine"] == "sb3", "mc_return"].to_numpy()
        if min(len(fleet), len(sb3)) < 2:
            lines.append(f"| {algo} | {env} | {len(fleet)} | {len(sb3)} | {fleet.mean():.1f} | - | not enough runs yet | - |")
            continue
        low, high = bootstrap_difference(fleet, sb3)
        p = permutation_p_value(fleet, sb3) if math.comb(len(fleet) + len(sb3), len(fleet)) <= 500_000 else float("nan")
        lines.append(
            f"| {algo} | {env} | {len(fleet)} | {len(sb3)} | {fleet.mean():.1f} | {sb3.mean():.1f} | "
            f"{fleet.mean() - sb3.mean():+.1f} "
            f"[{low:+.1f}, {high:+.1f}] | {p:.2f} |"
        )
    compute = {engine: task_seconds(out / "runs" / engine / "equivalence") for engine in ("fleet", "sb3")}
    lines += [
        "",
        f"Compute of the runs in this invocation's run folders (the sum of the tasks' own wall clocks, one core each; "
        f"runs read from equivalence.csv not counted): fleet "
        f"{compute['fleet'][0] / 60:.1f} min for {compute['fleet'][1]} runs, sb3 {compute['sb3'][0] / 60:.1f} min for "
        f"{compute['sb3'][1]} runs: {compute['fleet'][0] / max(compute['fleet'][1], 1):.0f} s against "
        f"{compute['sb3'][0] / max(compute['sb3'][1], 1):.0f} s a run.",
        "",
    ]
    (out / "equivalence.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
