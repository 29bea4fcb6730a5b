"""The defaults study (``docs/defaults.md``): collect the fleet's runs, confirm the winner with the SB3 class, report.

    python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults_<candidate>.yml --out results/defaults/runs
    python benchmarks/defaults_study.py collect            # runs' final and intermediate returns -> study.csv
    python benchmarks/defaults_study.py confirm --workers 2   # held-out seeds, the SB3 class -> confirm.csv
    python benchmarks/defaults_study.py report             # the rule applied -> REPORT.md, defaults_curves.png

``confirm`` trains ``DBRM("MlpPolicy", env, seed=s, **DUELING_EXPLORE_HYPERPARAMS)`` (the winner, the class defaults
while it ran) on Acrobot-v1 and CartPole-v1, on seeds
100 to 109, which no study run used, then plays 20 greedy episodes from
seeded initial states (``evaluate_protocol``, ε = 0, seed 10 000 + s). Each finished run is written to
``confirm.csv`` at once, and a rerun skips it.
"""

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import torch as th

from sb3_dbrm import DBRM, DSBRM, PNormDBRM
from sb3_dbrm.common.evaluation import evaluate_protocol
from sb3_dbrm.common.thesis import DUELING_EXPLORE_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.experiments.speed import cpu_model
from sb3_dbrm.experiments.storage import atomic_write_bytes
from sb3_dbrm.reports import defaults as rule

OUT = Path("results/defaults")
RUNS = OUT / "runs"
ALGO_NAMES = {"dbrm": "DBRM", "pnorm_dbrm": "PNormDBRM (p = 10)", "dsbrm": "DSBRM", "dqn": "DQN"}
# the sweeps of the study: candidate name per sweep (the reference is SB3's DQN at SB3's defaults)
SWEEPS: dict[str, str] = {
    "defaults_thesis": "thesis",
    "defaults_dueling": "dueling",
    "defaults_dueling_explore": "dueling_explore",
    # rule 5's rows: PNormDBRM at the DBRM winner's settings (one of these is run, the winner's)
    "defaults_pnorm_dueling": "dueling",
    "defaults_pnorm_dueling_explore": "dueling_explore",
    "defaults_dqn_sb3": "SB3 defaults",
}
CONFIRM_SEEDS = tuple(range(100, 110))
CONFIRM_ARMS = (("defaults", "Acrobot-v1"), ("defaults", "CartPole-v1"))
CONFIRM_FIELDS = ["settings", "env", "seed", "timesteps", "score", "train_seconds", "cpu"]
ALGOS = {"dbrm": DBRM, "pnorm_dbrm": PNormDBRM, "dsbrm": DSBRM}


def write_frame(frame: pd.DataFrame, path: Path) -> None:
    atomic_write_bytes(path, frame.to_csv(index=False, float_format="%.6g").encode())


# ---- collect ---------------------------------------------------------------------------------------------------


STUDY_COLUMNS = ["candidate", "algo", "env", "seed", "timestep", "score", "terminations"]


def sweep_rows(runs: Path, sweep: str) -> pd.DataFrame | None:
    """
    The rows of a sweep's finished runs, from each run's own ``results.csv`` (the sweep's is written only when the
    whole sweep has finished), with ``score`` the evaluation's return; ``None`` (and a line) when none has finished.
    """
    paths = sorted(path.parent / "results.csv" for path in (runs / sweep).glob("*/done.json"))
    if not paths:
        print(f"{sweep}: no finished runs yet", file=sys.stderr)
        return None
    rows = pd.concat([pd.read_csv(path) for path in paths], ignore_index=True)
    print(f"{sweep}: {rows['run_id'].nunique()} runs")
    return rows.assign(score=rows["mc_return"])


def collect(args: argparse.Namespace) -> None:
    frames = []
    for sweep, candidate in SWEEPS.items():
        rows = sweep_rows(RUNS, sweep)
        if rows is not None:
            frames.append(rows.assign(candidate=candidate)[STUDY_COLUMNS])
    write_study(frames, OUT / "study.csv")


def write_study(frames: list[pd.DataFrame], path: Path) -> None:
    """The collected runs' rows, in one sorted table."""
    frame = pd.concat(frames, ignore_index=True).sort_values(["candidate", "algo", "env", "seed", "timestep"])
    write_frame(frame, path)
    print(f"wrote {path} ({len(frame)} rows)")


# ---- confirm ---------------------------------------------------------------------------------------------------


def confirm_run(settings: str, env_id: str, seed: int) -> dict[str, object]:
    """Train the SB3 class at its defaults (or the thesis's settings) on a held-out seed, then its greedy score."""
    # "defaults": the study's winner, which were the class defaults while the confirmation ran (it failed rule 4,
    # and the class defaults went back to the thesis's): given explicitly, so that a resumed run trains the same
    kwargs = dict(DUELING_EXPLORE_HYPERPARAMS) if settings == "defaults" else dict(THESIS_HYPERPARAMS)
    return train_and_score(settings, kwargs, env_id, seed)


def train_and_score(settings: str, kwargs: dict, env_id: str, seed: int) -> dict[str, object]:
    """``DBRM("MlpPolicy", env_id, seed=seed, **kwargs)`` trained for the env's budget, then 20 greedy episodes."""
    th.set_num_threads(1)
    timesteps = rule.BUDGETS[env_id]
    start = time.perf_counter()
    model = DBRM("MlpPolicy", env_id, seed=seed, device="cpu", **kwargs).learn(timesteps)
    seconds = time.perf_counter() - start
    score = evaluate_protocol(model, env_id, n_episodes=20, epsilon=0.0, seed=10_000 + seed).mean
    return dict(
        settings=settings,
        env=env_id,
        seed=seed,
        timesteps=timesteps,
        score=score,
        train_seconds=round(seconds, 1),
        cpu=cpu_model(),
    )


def confirm(args: argparse.Namespace) -> None:
    path = OUT / "confirm.csv"
    done = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=CONFIRM_FIELDS)
    finished = {(row.settings, row.env, int(row.seed)) for row in done.itertuples()}
    todo = [(s, e, seed) for s, e in CONFIRM_ARMS for seed in CONFIRM_SEEDS if (s, e, seed) not in finished]
    print(f"{len(todo)} of {len(CONFIRM_ARMS) * len(CONFIRM_SEEDS)} runs to go, {args.workers} workers, {cpu_model()}")
    rows = done.to_dict("records")
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(confirm_run, *task) for task in todo]
        for future in as_completed(futures):
            row = future.result()
            rows.append(row)
            write_frame(pd.DataFrame(rows, columns=CONFIRM_FIELDS), path)
            print(f"{row['settings']} {row['env']} seed {row['seed']}: {row['score']:.1f} ({row['train_seconds']} s)")


# ---- report ----------------------------------------------------------------------------------------------------


def final_scores(study: pd.DataFrame) -> pd.DataFrame:
    """Each run's last evaluation: the score of the rule."""
    last = study.groupby(["candidate", "algo", "env", "seed"])["timestep"].transform("max")
    return study[study["timestep"] == last]


def _interval(row: pd.Series) -> str:
    return f"{row['iqm']:.1f} [{row['iqm_low']:.1f}, {row['iqm_high']:.1f}]"


def summary_table(summary: pd.DataFrame) -> list[str]:
    lines = [
        "| algorithm | candidate | "
        + " | ".join(f"{env} ({rule.BUDGETS[env] // 1000}k)" for env in rule.ENVS)
        + " | mean normalized |",
        "|---|---|" + "---|" * len(rule.ENVS) + "---:|",
    ]
    for (algo, candidate), group in summary.groupby(["algo", "candidate"], sort=False):
        cells = []
        normalized = []
        for env in rule.ENVS:
            row = group[group["env"] == env]
            if row.empty:
                cells.append("")
                continue
            row = row.iloc[0]
            normalized.append(row["normalized"])
            cells.append(f"{_interval(row)}, learned {row['learned']}/{row['n']}")
        mean = f"{sum(normalized) / len(normalized):.3f}" if len(normalized) == len(rule.ENVS) else ""
        lines.append(f"| {ALGO_NAMES.get(algo, algo)} | `{candidate}` | " + " | ".join(cells) + f" | {mean} |")
    return lines


def curves(study: pd.DataFrame, path: Path, envs: tuple[str, ...] = rule.ENVS) -> None:
    figure, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 4))
    for axis, env in zip(axes, envs, strict=True):
        rows = study[(study["env"] == env) & (study["algo"].isin(["dbrm", "dqn"]))]
        for (algo, candidate), group in rows.groupby(["algo", "candidate"], sort=False):
            by_step = group.groupby("timestep")["score"]
            label = f"{ALGO_NAMES[algo]}, {candidate}"
            axis.plot(by_step.mean().index, by_step.mean().to_numpy(), marker="o", label=label)
            # every seed, faint: the mean hides a split into learners and non-learners
            for _, seed_rows in group.groupby("seed"):
                axis.plot(seed_rows["timestep"], seed_rows["score"], color=axis.lines[-1].get_color(), alpha=0.12)
        n = rows["seed"].nunique()
        axis.set_title(f"{env}: greedy return, 20 episodes (n = {n} seeds)")
        axis.set_xlabel("environment steps")
        axis.axhline(rule.LEARNED[env], color="gray", linestyle=":", linewidth=1)
    axes[0].set_ylabel("return (mean over seeds; faint: each seed)")
    axes[-1].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def confirmation_verdict(
    confirm_frame: pd.DataFrame, settings: str = "defaults", seeds: tuple[int, ...] = CONFIRM_SEEDS, name: str = "Rule 4"
) -> str:
    """Rule 4 (stage 2: rule 3) on the Acrobot runs so far: met, failed, or still open."""
    acrobot = confirm_frame[(confirm_frame["settings"] == settings) & (confirm_frame["env"] == "Acrobot-v1")]
    n, learned = len(acrobot), int((acrobot["score"] >= rule.LEARNED["Acrobot-v1"]).sum())
    total = len(seeds)
    needed = int(rule.MIN_ACROBOT_LEARNED * total)
    if learned >= needed:
        state = "**met**"
    elif learned + (total - n) < needed:
        state = "**not met**: the defaults fail the bar on held-out seeds"
    else:
        state = f"open: {total - n} runs to go"
    return f"{name} (Acrobot-v1, {learned} of {n} run at -150 or more; the bar is {needed} of {total}): {state}."


def report(args: argparse.Namespace) -> None:
    study = pd.read_csv(OUT / "study.csv")
    finals = final_scores(study)
    summary = rule.summarize(finals)
    write_frame(summary, OUT / "summary.csv")
    choice = rule.choose(summary, "dbrm")
    curves(study, OUT / "defaults_curves.png")
    lines = [
        "# The defaults study",
        "",
        "Pre-registered in `docs/defaults.md` (committed before the first run). Made by "
        "`python benchmarks/defaults_study.py collect && python benchmarks/defaults_study.py report` from "
        "`study.csv`; the runs are the fleet's (`python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults_*.yml "
        "--out results/defaults/runs`).",
        "",
        "Score: the final greedy return (20 episodes, ε = 0). IQM with its 95% stratified-bootstrap CI over seeds 0-9 "
        "(n = 10 per cell); learned: runs at or above "
        + ", ".join(f"{env} {rule.LEARNED[env]:g}" for env in rule.ENVS)
        + "; normalized: (IQM - random) / (threshold - random).",
        "",
        *summary_table(summary),
        "",
        "![learning curves](defaults_curves.png)",
        "",
        "## The rule applied (DBRM)",
        "",
    ]
    for candidate in rule.CANDIDATES:
        mark = "admissible" if choice.admissible[candidate] else "not admissible"
        lines.append(
            f"- `{candidate}`: {mark}: {choice.reasons[candidate]}; mean normalized {choice.mean_normalized[candidate]:.3f}"
        )
    verdict = "meets the bar" if choice.met_bar else "does NOT meet the bar (rule 3): the defaults stay the thesis's"
    lines += ["", f"**Winner: `{choice.winner}`**, which {verdict}.", ""]
    pnorm = summary[summary["algo"] == "pnorm_dbrm"]
    complete = {c for c in set(pnorm["candidate"]) if (pnorm["candidate"] == c).sum() == len(rule.ENVS)}
    if {rule.BASELINE, choice.winner} <= complete and choice.winner != rule.BASELINE:
        takes, why = rule.takes_winner(summary, "pnorm_dbrm", choice.winner)
        verdict = f"{'takes' if takes else 'does not take'} `{choice.winner}`: {why}"
    else:
        missing = sorted({rule.BASELINE, choice.winner} - complete)
        verdict = (
            f"keeps the thesis's settings: its rows of {', '.join(f'`{c}`' for c in missing)} are not complete (not run "
            "in the study's sitting), and rule 5 changes nothing without them"
        )
    lines.append(f"- PNormDBRM (rule 5) {verdict}.")
    lines.append(
        "- DSBRM (rule 5, amended) takes DBRM's decision: on these deterministic envs its second sample is the first, "
        "so its loss and its rows are DBRM's."
    )
    confirm_path = OUT / "confirm.csv"
    if confirm_path.exists():
        confirm_frame = pd.read_csv(confirm_path)
        cpus = ", ".join(sorted(set(confirm_frame["cpu"])))
        lines += [
            "",
            "## Confirmation on held-out seeds, with the SB3 class (rule 4)",
            "",
            '`python benchmarks/defaults_study.py confirm --workers 2`: `DBRM("MlpPolicy", env, seed=s).learn(steps)` '
            f"with the winner's settings (the class defaults while it ran), seeds {CONFIRM_SEEDS[0]} to {CONFIRM_SEEDS[-1]} "
            f"planned ({confirm_frame['seed'].nunique()} of them run), which no study run "
            f"used; 20 greedy episodes each (seed 10 000 + s); {cpus}. "
            "Rule 4's bar: at least 9 of the 10 Acrobot-v1 runs at -150 or more.",
            "",
            *rule.confirm_lines(confirm_frame),
            "",
            confirmation_verdict(confirm_frame),
        ]
    atomic_write_bytes(OUT / "REPORT.md", ("\n".join(lines) + "\n").encode())
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("collect")
    confirm_parser = commands.add_parser("confirm")
    confirm_parser.add_argument("--workers", type=int, default=2)
    commands.add_parser("report")
    args = parser.parse_args(argv)
    {"collect": collect, "confirm": confirm, "report": report}[args.command](args)


if __name__ == "__main__":
    main()
