"""
``python -m sb3_dbrm reproduce [EXPERIMENT ...|all] --profile quick|thesis|deepq|... --out DIR``: the thesis's experiments,
figures and claims from one command.

Each experiment is a sweep of the shipped specs (``sb3_dbrm/experiments/specs``), resized by the profile, run
with the resumable sweep runner under ``DIR/runs`` (a rerun of the command redoes only what is unfinished);
then the figures (PNG), the tables and the verdict of each claim go to ``DIR/REPORT.md``. An experiment whose
runs are not all done (``--report-only`` trains nothing and reports on the runs finished so far) says "N of M runs
done" instead of verdicts.
"""

import argparse
import os
import sys
import time
from collections.abc import Collection
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sb3_dbrm.common.checks import int_at_least, output_folder
from sb3_dbrm.experiments.executors import EXECUTORS
from sb3_dbrm.experiments.plan import plan
from sb3_dbrm.experiments.plan_table import plan_text
from sb3_dbrm.experiments.profiles import (
    EXPERIMENTS,
    PROFILES,
    SEMIGRADIENT_PROFILES,
    base_profile,
    experiment_envs,
    experiment_sweeps,
    planned_text,
    profile_experiments,
    profile_residual_weight,
    profile_settings,
    profile_spec,
)
from sb3_dbrm.experiments.rates import FLEET_OFFLINE_RATE, FLEET_ONLINE_RATE, SPEED_CHECK_ABOVE
from sb3_dbrm.experiments.reproduction import Reproduction
from sb3_dbrm.experiments.runner import DEFAULT_ENGINE, ENGINES
from sb3_dbrm.experiments.settings import settings_text
from sb3_dbrm.experiments.spec_checks import SpecError
from sb3_dbrm.experiments.speed import SPEED_MEMBERS, measure_speed
from sb3_dbrm.experiments.tables import TableError
from sb3_dbrm.reports.sections import steps_text
from sb3_dbrm.reports.stats import CONFIDENCE, N_RESAMPLES


def reproduce(
    experiments: list[str],
    profile: str,
    out: str | os.PathLike,
    workers: int,
    executor: str = "process",
    address: str | None = None,
    engine: str = DEFAULT_ENGINE,
    train: bool = True,
    progress: bool = True,
    envs: Collection[str] | None = None,
) -> list:
    """
    Run the experiments and write ``REPORT.md``, the figures and ``results.csv`` (every evaluation) to ``out``.

    An experiment whose runs are not all done (``train=False``, or runs another runner holds) gets a section that
    says how many are ("N of M runs done") instead of its figure, tables and verdicts.

    :param experiments: names from :data:`EXPERIMENTS`
    :param profile: ``quick``, ``thesis`` or ``smoke``
    :param out: the output folder
    :param workers: parallel runs
    :param executor: ``process`` or ``ray``
    :param address: Ray cluster address
    :param engine: ``fleet`` or ``sb3`` (see :func:`~sb3_dbrm.experiments.runner.run_sweep`)
    :param train: run what is unfinished first; ``False`` reports on the runs finished so far, training nothing
    :param progress: show a progress bar per experiment (runs done of its runs), the running sweep's, and a line
        per finished task, on stderr (a terminal redraws them; other output gets the lines, then the bars once)
    :param envs: train only the runs of these environments (``None``: all): a sitting too short for a section can
        finish it env by env; the report covers every run finished, a section with runs left saying how many
    :return: the sections (:class:`~sb3_dbrm.reports.sections.Section`), in order, with their claims' verdicts
    """
    from sb3_dbrm.reports.thesis import write_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    job = Reproduction(out, profile, workers, executor, address, engine, train, envs)
    console = Console(stderr=True, quiet=not progress, soft_wrap=True)
    columns = (TextColumn("{task.description:<8}"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"))
    with Progress(*columns, TimeElapsedColumn(), console=console, disable=not progress) as job.display:
        if train:
            job.add_bars(experiments)
            # every sweep's unfinished runs together: one sweep's tasks fill the workers another's leave idle
            job.train_sweeps(name for experiment in experiments for name in experiment_sweeps(experiment))
        sections = [job.section(experiment) for experiment in experiments]
    job.display = None
    total = time.perf_counter() - start
    job.write_record()
    flags = f" --workers {workers} --engine {engine}" + ("" if train else " --report-only")
    flags += "".join(f" --env {env_id}" for env_id in envs or ())
    others = [experiment for experiment in profile_experiments(profile) if experiment not in experiments]
    lines = [
        f"# Reproduction of the thesis's experiments: profile `{profile}`",
        "",
        f"Made by `python -m sb3_dbrm reproduce {' '.join(experiments)} --profile {profile} --out {out}{flags}`"
        f" in {total / 60:.1f} minutes ({os.cpu_count()} CPUs)."
        + (f" Not in this report: {', '.join(others)}." if others else ""),
        *(
            [
                "Settings: OpenAI Baselines `deepq.learn`'s, the thesis's stated settings with deepq's other defaults"
                " (`docs/deepq.md`);",
                "the Q-learning arm is Double DQN, and every online run restores its best checkpoint at the end.",
            ]
            if profile_settings(profile) == "deepq"
            else []
        ),
        *(
            [
                f"A semi-gradient candidate of the `{base_profile(profile)}` profile (`docs/candidates.md`): its DBRM and"
                " p-norm runs stop the gradient at the target (`residual_weight=0`); its other runs are the base's.",
            ]
            if profile_residual_weight(profile) == 0.0
            else []
        ),
        *filter(None, [planned_text(profile)]),
        f"Every figure shows the mean over seeds with its {CONFIDENCE:.0%} bootstrap CI ({steps_text(N_RESAMPLES)} resamples,"
        " scipy.stats.bootstrap)" + (";" if job.specs else "."),
        *settings_text(job.specs.values()).splitlines(),
        "",
        "Minutes: this invocation's wall clock (training: until the sweep's last task ended, the sweeps training",
        "together on one pool of workers), and the sum over the experiment's runs and datasets of each one's",
        "own wall clock when it ran (a fleet's members: each its share of the fleet's, a resumed fleet's earlier",
        "attempts included up to the checkpoint it resumed from; runs finished by an earlier invocation are reused,",
        "not redone, from their folders or from `results.csv` and `runs.csv`).",
        "",
        "| experiment | what ran | minutes, this invocation | minutes, sum over runs |",
        "|---|---|---:|---:|",
    ]
    lines += [
        f"| {name} | {job.descriptions.get(name, '')} | {job.seconds.get(name, 0.0) / 60:.1f} | {job.run_minutes(name)} |"
        for name in job.seconds
    ]
    if job.mismatches:
        lines += [
            "",
            "**Runs trained again for their models that did not give their recorded evaluations** (reported with"
            " their new ones): " + ", ".join(f"`{sweep}/{run_id}`" for sweep, run_id in job.mismatches) + ".",
        ]
    lines.append("")
    write_report(sections, out / "REPORT.md", "\n".join(lines))
    return sections


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm reproduce", description=__doc__)
    parser.add_argument("experiments", nargs="*", default="all", choices=[*EXPERIMENTS, "all"], metavar="EXPERIMENT")
    parser.add_argument("--profile", choices=list(PROFILES), default="quick")
    parser.add_argument("--out", type=output_folder, default=None, help="output folder (default: results/PROFILE)")
    parser.add_argument("--workers", type=int_at_least(1), default=os.cpu_count() or 1)
    parser.add_argument("--executor", choices=EXECUTORS, default="process")
    parser.add_argument("--address", default=None, help="Ray cluster address (auto or HOST:PORT)")
    parser.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE, help=f"fleet or sb3 (default: {DEFAULT_ENGINE})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars nor per-run lines")
    parser.add_argument(
        "--env",
        action="append",
        default=None,
        metavar="ENV_ID",
        help="train only the runs of this environment (repeat for several); the report covers every run finished",
    )
    parser.add_argument(
        "--reuse-from",
        type=Path,
        default=None,
        metavar="DIR",
        help="for a semi-gradient profile: copy from DIR, its base profile's output folder, the finished runs whose"
        " configuration is the same in both (the Q-learning arms, DSBRM) instead of training them again",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing: write the report from the runs finished so far (a section whose runs are not all done"
        " says N of M runs done)",
    )
    args = parser.parse_args(argv)
    if args.address is not None and args.executor != "ray":
        parser.error("--address is for --executor ray")
    if args.env is not None and args.report_only:
        parser.error("--env picks the runs to train, and --report-only trains nothing: give one of them")
    if args.out is None:
        try:
            args.out = output_folder(f"results/{args.profile}")
        except argparse.ArgumentTypeError as error:
            parser.error(f"argument --out: {error}")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            parser.error("--executor ray needs Ray: pip install 'sb3-dbrm[ray]'")
    if args.reuse_from is not None and args.profile not in SEMIGRADIENT_PROFILES:
        parser.error(f"argument --reuse-from: for a semi-gradient profile ({', '.join(SEMIGRADIENT_PROFILES)})")
    if args.reuse_from is not None and not (args.reuse_from / "results.csv").is_file():
        parser.error(f"argument --reuse-from: {args.reuse_from} has no results.csv (the output folder of a reproduction)")
    allowed = profile_experiments(args.profile)
    experiments = list(allowed) if "all" in args.experiments else list(dict.fromkeys(args.experiments))
    refused = [experiment for experiment in experiments if experiment not in allowed]
    if refused:
        parser.error(
            f"argument EXPERIMENT: {', '.join(refused)} is not an experiment of profile {args.profile}"
            f" (choose from {', '.join(allowed)}): the factor study varies the residual weight itself"
        )
    try:
        for experiment in experiments:  # every spec is checked before anything runs
            for name in experiment_sweeps(experiment):
                profile_spec(name, args.profile)
        envs = None if args.env is None else list(dict.fromkeys(args.env))
        if envs is not None:
            known = experiment_envs(experiments, args.profile)
            unknown = [env_id for env_id in envs if env_id not in known]
            if unknown:
                parser.error(
                    f"argument --env: {', '.join(unknown)} is not an environment of {' '.join(experiments)}"
                    f" (choose from {', '.join(known) or 'none: these experiments have no runs'})"
                )
        if args.reuse_from is not None:
            from sb3_dbrm.experiments.reuse import reuse_record

            sweeps = [name for experiment in experiments for name in experiment_sweeps(experiment)]
            source = base_profile(args.profile)
            n_reused = reuse_record(args.reuse_from, args.out, sweeps, args.profile, source)
            print(f"--reuse-from: {n_reused} finished runs of {args.reuse_from} (profile {source}) copied to {args.out}")
        plans = plan(experiments, args.profile, args.out, args.workers, args.engine, envs=envs)
        speed = None
        if not args.report_only and sum(p.seconds for p in plans) > SPEED_CHECK_ABOVE:
            speed = measure_speed(FLEET_OFFLINE_RATE[SPEED_MEMBERS], online_reference=FLEET_ONLINE_RATE[SPEED_MEMBERS])
            factors = (speed.factor, speed.online_factor)
            plans = plan(experiments, args.profile, args.out, args.workers, args.engine, *factors, envs=envs)
        print(plan_text(plans, experiments, args.workers, args.engine, speed))
        if envs is not None:
            print(f"--env: only the runs of {', '.join(envs)} are planned and trained; the report covers every run done")
        if args.report_only:
            print("--report-only: nothing is trained; the report covers the runs done")
        sys.stdout.flush()
        sections = reproduce(
            experiments,
            args.profile,
            args.out,
            args.workers,
            args.executor,
            args.address,
            args.engine,
            train=not args.report_only,
            progress=not args.no_progress,
            envs=envs,
        )
    except (SpecError, TableError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for section in sections:
        if section.progress is not None:
            print(f"{section.progress:>15}: {section.title} (no verdicts yet)")
        for claim in section.verdicts:
            print(f"{claim.verdict:>15}: {claim.claim} ({claim.label}; {claim.evidence})")
    return 0
