"""The defaults study's stage 2 (``docs/defaults.md``): three variants of stage 1's winner, then the confirmation.

    python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults2_<spec>.yml --out results/defaults2/runs
        (<spec>: acrobot, acrobot_huber, cartpole, cartpole_huber)
    python benchmarks/defaults_stage2.py collect             # the runs' returns -> results/defaults2/study.csv
    python benchmarks/defaults_stage2.py confirm --workers 2 # the rule's winner, the SB3 class, seeds 200-209
    python benchmarks/defaults_stage2.py report              # the rule applied -> results/defaults2/REPORT.md
    python benchmarks/defaults_stage2.py readme [--write]    # the README's quick-start table, from confirm.csv

``confirm`` trains ``DBRM("MlpPolicy", env, seed=s, **WINNER)`` with ``WINNER`` stage 1's
``DUELING_EXPLORE_HYPERPARAMS`` and the rule's winner's change (:data:`sb3_dbrm.reports.defaults.STAGE2_CANDIDATES`),
Acrobot-v1 first, then CartPole-v1 (``--env`` picks); it refuses to run when no candidate is admissible. Each
finished run is written to ``confirm.csv`` at once, and a rerun skips it.
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import pandas as pd
from defaults_study import (
    CONFIRM_FIELDS,
    STUDY_COLUMNS,
    _interval,
    confirmation_verdict,
    curves,
    final_scores,
    sweep_rows,
    train_and_score,
    write_frame,
    write_study,
)

from sb3_dbrm.common.thesis import DUELING_EXPLORE_HYPERPARAMS
from sb3_dbrm.experiments.storage import atomic_write_bytes
from sb3_dbrm.reports import defaults as rule

OUT = Path("results/defaults2")
RUNS = OUT / "runs"
STAGE1 = Path("results/defaults")
# each sweep's loss (its runs' batch size is a grid key, a column of their results)
SWEEPS = {
    "defaults2_acrobot": "squared",
    "defaults2_acrobot_huber": "huber",
    "defaults2_cartpole": "squared",
    "defaults2_cartpole_huber": "huber",
}
# stage 2b: PNormDBRM's rows, each sweep one setting
PNORM_SWEEPS = {"defaults2_pnorm_thesis": rule.BASELINE, "defaults2_pnorm_de_batch128": "de_batch128"}
ENVS = ("CartPole-v1", "Acrobot-v1")
CONFIRM_SEEDS = tuple(range(200, 210))


def candidate_of(batch_size: int, loss: str) -> str:
    """The stage-2 candidate whose change from ``dueling_explore`` is this batch size and loss."""
    base = {"batch_size": DUELING_EXPLORE_HYPERPARAMS["batch_size"], "loss": "squared"}  # the control's
    for name, change in rule.STAGE2_CANDIDATES.items():
        if {**base, **change} == {"batch_size": batch_size, "loss": loss}:
            return name
    raise ValueError(f"no stage-2 candidate has batch_size={batch_size}, loss={loss!r}")


def winner_kwargs(candidate: str) -> dict:
    """The keyword arguments of a candidate: stage 1's winner and the candidate's change."""
    return {**DUELING_EXPLORE_HYPERPARAMS, **rule.STAGE2_CANDIDATES[candidate]}


def collect(args: argparse.Namespace) -> None:
    frames = []
    for sweep, loss in SWEEPS.items():
        rows = sweep_rows(RUNS, sweep)
        if rows is not None:
            names = [candidate_of(int(batch), loss) for batch in rows["batch_size"]]
            frames.append(rows.assign(candidate=names)[STUDY_COLUMNS])
    for sweep, candidate in PNORM_SWEEPS.items():
        rows = sweep_rows(RUNS, sweep)
        if rows is not None:
            frames.append(rows.assign(candidate=candidate)[STUDY_COLUMNS])
    write_study(frames, OUT / "study.csv")


def decide() -> tuple[pd.DataFrame, rule.Choice, float]:
    """The study's summary, the rule's decision, and the stage-1 CartPole IQM it compares with."""
    summary = rule.summarize(final_scores(pd.read_csv(OUT / "study.csv")))
    stage1 = pd.read_csv(STAGE1 / "summary.csv")
    thesis = stage1[(stage1["candidate"] == rule.BASELINE) & (stage1["algo"] == "dbrm") & (stage1["env"] == "CartPole-v1")]
    thesis_iqm = float(thesis["iqm"].iloc[0])
    return summary, rule.choose_stage2(summary, thesis_iqm), thesis_iqm


def confirm(args: argparse.Namespace) -> None:
    _, choice, _ = decide()
    if not choice.met_bar:
        sys.exit("no stage-2 candidate is admissible: there is nothing to confirm (the defaults stay the thesis's)")
    path = OUT / "confirm.csv"
    done = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=CONFIRM_FIELDS)
    finished = {(row.settings, row.env, int(row.seed)) for row in done.itertuples()}
    envs = args.env or ["Acrobot-v1", "CartPole-v1"]
    todo = [(choice.winner, env, seed) for env in envs for seed in CONFIRM_SEEDS]
    todo = [task for task in todo if task not in finished]
    print(f"winner {choice.winner}: {len(todo)} runs to go, {args.workers} workers")
    rows = done.to_dict("records")
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(train_and_score, name, winner_kwargs(name), env, seed) for name, env, seed in todo]
        for future in as_completed(futures):
            row = future.result()
            rows.append(row)
            write_frame(pd.DataFrame(rows, columns=CONFIRM_FIELDS), path)
            print(f"{row['settings']} {row['env']} seed {row['seed']}: {row['score']:.1f} ({row['train_seconds']} s)")


def control_lines(study: pd.DataFrame) -> list[str]:
    """The control's seeds 0-9 against stage 1's runs of the same settings and seeds."""
    stage1 = final_scores(pd.read_csv(STAGE1 / "study.csv"))
    stage1 = stage1[(stage1["candidate"] == "dueling_explore") & (stage1["algo"] == "dbrm")]
    ours = final_scores(study)
    ours = ours[(ours["candidate"] == "dueling_explore") & (ours["algo"] == "dbrm") & (ours["seed"] < 10)]
    joined = ours.merge(stage1, on=["env", "seed"], suffixes=("", "_stage1"))
    parts = []
    for env, rows in joined.groupby("env", sort=False):
        bar = rule.LEARNED[env]
        parts.append(
            f"{env}: {int((rows['score'] == rows['score_stage1']).sum())} of {len(rows)} final scores equal, "
            f"{int((rows['score'] >= bar).sum())} learned here against {int((rows['score_stage1'] >= bar).sum())} "
            f"in stage 1, mean {rows['score'].mean():.1f} against {rows['score_stage1'].mean():.1f}"
        )
    return [
        "The control on seeds 0 to 9 against stage 1's runs of the same settings and seeds: " + "; ".join(parts) + ". "
        "Stage 1 ran before the fleet's DBRM update was made its SB3 class's bit for bit (2026-12-22, commit 8cb4823), "
        "which changed its float rounding, so equal runs were not expected: the control is a second sample of the "
        "same settings."
    ]


def pnorm_lines(summary: pd.DataFrame) -> list[str]:
    """Stage 2b: PNormDBRM's rows (p = 10) and rule 5's verdict on them."""
    pnorm = summary[summary["algo"] == "pnorm_dbrm"]
    lines = ["## PNormDBRM's rows (stage 2b, rule 5)", ""]
    settings = list(PNORM_SWEEPS.values())
    planned = 20 * len(settings) * len(ENVS)  # seeds 0 to 19 on each env (docs/defaults.md, stage 2b)
    if int(pnorm["n"].sum()) < planned:
        return [*lines, f"{int(pnorm['n'].sum())} of {planned} runs done: no verdict yet.", ""]
    lines += ["| PNormDBRM (p = 10) at | CartPole-v1 (50k) | Acrobot-v1 (100k) |", "|---|---|---|"]
    for name in settings:
        cells = [pnorm[(pnorm["candidate"] == name) & (pnorm["env"] == env)].iloc[0] for env in ENVS]
        lines.append(f"| `{name}` | " + " | ".join(f"{_interval(c)}, learned {c['learned']}/{c['n']}" for c in cells) + " |")
    takes, why = rule.takes_winner(summary, "pnorm_dbrm", "de_batch128", ENVS)
    verdict = "takes `de_batch128` as its defaults" if takes else "keeps the thesis's settings"
    return [*lines, "", f"PNormDBRM {verdict}: {why}.", ""]


def report(args: argparse.Namespace) -> None:
    study = pd.read_csv(OUT / "study.csv")
    summary, choice, thesis_iqm = decide()
    write_frame(summary, OUT / "summary.csv")
    curves(study, OUT / "defaults2_curves.png", ENVS)
    lines = [
        "# The defaults study, stage 2",
        "",
        "Pre-registered in `docs/defaults.md` (stage 2, committed before the first run). Made by "
        "`python benchmarks/defaults_stage2.py collect && python benchmarks/defaults_stage2.py report` from "
        "`study.csv`; the runs are the fleet's (`python -m sb3_dbrm run sb3_dbrm/experiments/specs/defaults2_*.yml "
        "--out results/defaults2/runs`). Every candidate is DBRM (residual weight 1), `dueling_explore` with a change.",
        "",
        "Score: the final greedy return (20 episodes, ε = 0). IQM with its 95% stratified-bootstrap CI; learned: "
        "runs at or above CartPole-v1 475, Acrobot-v1 -150.",
        "",
        "| candidate | change | CartPole-v1 (50k) | Acrobot-v1 (100k) |",
        "|---|---|---|---|",
    ]
    for candidate, change in rule.STAGE2_CANDIDATES.items():
        cells = []
        for env in ENVS:
            row = summary[(summary["candidate"] == candidate) & (summary["algo"] == "dbrm") & (summary["env"] == env)]
            if row.empty:
                cells.append("not run")
                continue
            row = row.iloc[0]
            cells.append(f"{_interval(row)}, learned {row['learned']}/{row['n']}")
        described = ", ".join(f"`{key}={value!r}`" for key, value in change.items()) or "none (the control)"
        lines.append(f"| `{candidate}` | {described} | " + " | ".join(cells) + " |")
    lines += ["", *control_lines(study), "", "![learning curves](defaults2_curves.png)", "", "## The rule applied", ""]
    for candidate in rule.STAGE2_CANDIDATES:
        mark = "admissible" if choice.admissible[candidate] else "not admissible"
        lines.append(f"- `{candidate}`: {mark}: {choice.reasons[candidate]}")
    if choice.met_bar:
        lines += ["", f"**Winner: `{choice.winner}`** (stage 1's `thesis` CartPole IQM: {thesis_iqm:.1f}).", ""]
    else:
        lines += ["", "**No candidate is admissible**: the defaults stay the thesis's (rule 2).", ""]
    lines += pnorm_lines(summary)
    confirm_path = OUT / "confirm.csv"
    if confirm_path.exists():
        confirm_frame = pd.read_csv(confirm_path)
        lines += [
            "## Confirmation on held-out seeds, with the SB3 class (rule 3)",
            "",
            '`python benchmarks/defaults_stage2.py confirm --workers 2`: `DBRM("MlpPolicy", env, seed=s, **WINNER)'
            f".learn(steps)`, seeds {CONFIRM_SEEDS[0]} to {CONFIRM_SEEDS[-1]}, which no run of either stage used; 20 "
            f"greedy episodes each (seed 10 000 + s); {', '.join(sorted(set(confirm_frame['cpu'])))}.",
            "",
            *rule.confirm_lines(confirm_frame),
            "",
            confirmation_verdict(confirm_frame, choice.winner, CONFIRM_SEEDS, "Rule 3"),
        ]
    atomic_write_bytes(OUT / "REPORT.md", ("\n".join(lines) + "\n").encode())
    print("\n".join(lines))


README = Path("README.md")
TABLE_START, TABLE_END = "<!-- defaults-table:start -->\n", "<!-- defaults-table:end -->"


def readme(args: argparse.Namespace) -> None:
    table = "\n".join(rule.confirm_lines(pd.read_csv(OUT / "confirm.csv")))
    print(table)
    if args.write:  # between the README's markers, where tests/test_defaults.py reads it back
        text = README.read_text()
        start, end = text.index(TABLE_START) + len(TABLE_START), text.index(TABLE_END)
        atomic_write_bytes(README, (text[:start] + table + "\n" + text[end:]).encode())
        print(f"wrote the table into {README}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("collect")
    confirm_parser = commands.add_parser("confirm")
    confirm_parser.add_argument("--workers", type=int, default=2)
    confirm_parser.add_argument("--env", action="append", choices=ENVS, help="only this env (repeat for both)")
    commands.add_parser("report")
    readme_parser = commands.add_parser("readme")
    readme_parser.add_argument("--write", action="store_true", help="put the table into README.md, between its markers")
    args = parser.parse_args(argv)
    {"collect": collect, "confirm": confirm, "report": report, "readme": readme}[args.command](args)


if __name__ == "__main__":
    main()
