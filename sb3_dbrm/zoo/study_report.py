"""
The report of a fleet study (``train -optimize --engine fleet``), and the export of its best trial.

``write_report(study, folder)`` writes, into ``folder``:

- ``trials.csv``: every trial (number, state, score, its seeds and each seed's return, the IQM at each evaluation,
  seconds, parameters);
- ``optimization_history.png`` and ``param_importances.png`` (Optuna's matplotlib plots, the importances by Optuna's
  default evaluator: PED-ANOVA in Optuna 5, fANOVA before, which needs scikit-learn; a plot that cannot be made is
  named in the report with the reason);
- ``best.yml``: the best complete trial over the entry the study started from, in the format of
  ``hyperparams/dbrm_tuned.yml``, with a provenance header (the study, its storage, the command);
- ``report.md``: the study's settings and budget, its trials, the best trial, the plots.

``python -m sb3_dbrm.zoo study-report --storage URL --study-name NAME [NAME ...] -o DIR [--export FILE]`` writes the
same from a storage (after all the workers of a study are done), and one YAML of several studies' winners.
"""

import argparse
import csv
import inspect
import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml
from optuna.trial import FrozenTrial, TrialState

from sb3_dbrm.fleet.settings import ALGORITHMS
from sb3_dbrm.zoo.samplers import ACTIVATION_FNS, convert_dbrm_params
from sb3_dbrm.zoo.validation import ZooConfigError

ACTIVATION_NAMES = {cls: f"nn.{cls.__name__}" for cls in ACTIVATION_FNS.values()}
HISTORY_PNG = "optimization_history.png"
IMPORTANCE_PNG = "param_importances.png"


def _state(trial: FrozenTrial) -> str:
    return trial.state.name.lower()


def _duration(trial: FrozenTrial) -> float | None:
    return None if trial.duration is None else trial.duration.total_seconds()


def trial_rows(study: optuna.Study) -> list[dict[str, Any]]:
    """
    One row per trial: ``number``, ``state``, ``score`` (a complete trial's IQM; a pruned one's last reported IQM),
    ``timestep`` (of the returns), ``seeds`` and ``returns`` (JSON lists, one return per seed, in the seeds' order),
    ``iqm_by_evaluation`` (JSON), ``seconds``, and ``params_<name>`` for every parameter of the study.

    :param study: the study
    :return: the rows
    """
    names = list(dict.fromkeys(name for trial in study.trials for name in trial.params))
    rows = []
    for trial in study.trials:
        attrs = trial.user_attrs
        duration = _duration(trial)
        row: dict[str, Any] = {
            "number": trial.number,
            "state": _state(trial),
            "score": "" if trial.value is None else trial.value,
            "timestep": attrs.get("timestep", ""),
            "seeds": json.dumps(attrs.get("seeds", [])),
            "returns": json.dumps(attrs.get("returns", [])),
            "iqm_by_evaluation": json.dumps(attrs.get("iqm_by_evaluation", [])),
            "seconds": "" if duration is None else round(duration, 1),
        }
        row.update({f"params_{name}": trial.params.get(name, "") for name in names})
        rows.append(row)
    return rows


def write_trials_csv(study: optuna.Study, path: str | Path) -> Path:
    """
    Write :func:`trial_rows` as a CSV.

    :param study: the study
    :param path: the file
    :return: the path
    """
    path = Path(path)
    rows = trial_rows(study)
    fields = list(rows[0]) if rows else ["number", "state", "score", "timestep", "seeds", "returns"]
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


def best_trial(study: optuna.Study) -> FrozenTrial | None:
    """The complete trial of the highest score (the first of equal ones), or ``None``."""
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return max(complete, key=lambda trial: trial.value) if complete else None  # type: ignore[arg-type,return-value]


def _counts(study: optuna.Study) -> dict[str, int]:
    counts: dict[str, int] = {}
    for trial in study.trials:
        counts[_state(trial)] = counts.get(_state(trial), 0) + 1
    return counts


def tuned_entry(study: optuna.Study) -> tuple[str, dict[str, Any], str]:
    """
    The best complete trial over the entry the study started from, as a hyperparameter file's entry.

    :param study: a fleet study (its user attributes say its env, steps and entry)
    :return: the env id, the entry (``n_timesteps`` the study's steps, ``policy_kwargs`` a string), a comment line
    :raises ZooConfigError: when the study has no complete trial
    """
    best = best_trial(study)
    if best is None:
        raise ZooConfigError(f"study {study.study_name!r} has no complete trial to export")
    attrs = study.user_attrs
    algo = attrs["algo"]
    hyperparams = convert_dbrm_params(best.params)
    policy_kwargs = hyperparams.pop("policy_kwargs")
    merged = {**attrs["entry"], **hyperparams, "n_timesteps": int(attrs["n_timesteps"])}
    merged["policy_kwargs"] = (
        f"dict(net_arch={policy_kwargs['net_arch']}, activation_fn={ACTIVATION_NAMES[policy_kwargs['activation_fn']]})"
    )
    order = ["n_timesteps", "policy", "policy_kwargs", *inspect.signature(ALGORITHMS[algo].__init__).parameters]
    entry = {key: merged[key] for key in order if key in merged}
    entry.update({key: merged[key] for key in sorted(merged) if key not in entry})
    counts = _counts(study)
    comment = (
        f"# study {study.study_name}: trial {best.number} of {len(study.trials)} ({counts.get('complete', 0)} complete, "
        f"{counts.get('pruned', 0)} pruned), IQM of its {attrs['seeds_per_trial']} seeds' final returns {best.value:.4g}"
    )
    return attrs["env"], entry, comment


def export_yaml(studies: Sequence[optuna.Study], path: str | Path) -> Path:
    """
    Write the best trial of each study (one env each, one algorithm for all) as a hyperparameter file, with a
    provenance header: each study's name, storage and command.

    :param studies: fleet studies with a complete trial each
    :param path: the ``.yml`` file
    :return: the path
    """
    algos = {study.user_attrs["algo"] for study in studies}
    envs = [study.user_attrs["env"] for study in studies]
    if len(algos) != 1 or len(set(envs)) != len(envs):
        raise ZooConfigError(
            f"--export: one file holds one algorithm's entries, one per env (got algos {sorted(algos)}, envs {envs})"
        )
    first = studies[0].user_attrs
    header = [
        f"# {first['algo']} tuned on the fleet engine (python -m sb3_dbrm.zoo train -optimize --engine fleet): each entry",
        "# is the entry the study started from with its best complete trial over it, n_timesteps the study's steps.",
        f"# A trial trained one fleet of seeds ({first['trial_seed_start']} + S t + j for trial t, S seeds per trial; no",
        f"# trial used the held-out seeds {first['held_out_seeds'][0]}-{first['held_out_seeds'][1]}) and was scored by the "
        "IQM of its seeds' final",
        f"# evaluations ({first['eval_episodes']} episodes each, ε = 0.02). Train it with: -conf <this file>.",
    ]
    blocks = []
    for study in studies:
        _, entry, comment = tuned_entry(study)
        attrs = study.user_attrs
        lines = [comment, f"#   storage: {attrs['storage']}", f"#   command: {attrs['command']}"]
        blocks.append("\n".join(lines) + "\n" + yaml.safe_dump({attrs["env"]: entry}, sort_keys=False))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("\n".join(header) + "\n\n" + "\n".join(blocks))
    tmp.replace(path)  # nothing half-written
    return path


def _plots(study: optuna.Study, folder: Path) -> dict[str, str | None]:
    """Optuna's two plots as PNG files: file name -> ``None`` if made, else why not."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    from matplotlib import pyplot as plt
    from optuna.visualization.matplotlib import plot_optimization_history, plot_param_importances

    n_complete = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    outcome: dict[str, str | None] = {}
    for name, plot in (
        (HISTORY_PNG, lambda: plot_optimization_history(study)),
        (IMPORTANCE_PNG, lambda: plot_param_importances(study)),
    ):
        if name == IMPORTANCE_PNG and n_complete < 2:
            outcome[name] = f"not made: parameter importances need at least 2 complete trials (the study has {n_complete})"
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Optuna's matplotlib plots are "experimental"
                axes = plot()
            figure = axes.get_figure(root=True)
            assert figure is not None
            figure.tight_layout()
            figure.savefig(folder / name, dpi=100)
            outcome[name] = None
        except Exception as error:  # a plot is a convenience: its failure is reported, not raised
            outcome[name] = f"not made: {type(error).__name__}: {error}"
        finally:
            plt.close("all")
    return outcome


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def report_markdown(study: optuna.Study, plots: dict[str, str | None] | None, exported: bool) -> str:
    """
    The report's text.

    :param study: a fleet study
    :param plots: :func:`_plots`' outcome, or ``None`` if the plots were skipped
    :param exported: whether ``best.yml`` was written
    :return: Markdown
    """
    attrs = study.user_attrs
    counts = _counts(study)
    starts = [trial.datetime_start for trial in study.trials if trial.datetime_start is not None]
    ends = [trial.datetime_complete for trial in study.trials if trial.datetime_complete is not None]
    durations = [d for d in (_duration(trial) for trial in study.trials) if d is not None]
    wall = (max(ends) - min(starts)).total_seconds() if starts and ends else float("nan")
    lines = [
        f"# Study `{study.study_name}`: {attrs['algo']} on {attrs['env']}, each trial a fleet of seeds",
        "",
        "Written by `python -m sb3_dbrm.zoo study-report` (or at the end of the study) from its storage; the numbers",
        "are the storage's.",
        "",
        f"- Storage: `{attrs['storage']}`; the first worker's command:",
        "",
        "  ```bash",
        f"  {attrs['command']}",
        "  ```",
        "",
        f"- Each trial: one fleet of {attrs['seeds_per_trial']} seeds (trial t: {attrs['trial_seed_start']} + "
        f"{attrs['seeds_per_trial']} t + j; held-out seeds {attrs['held_out_seeds'][0]}-{attrs['held_out_seeds'][1]} "
        f"used by none), {attrs['n_timesteps']} steps, {attrs['n_evaluations']} evaluations after the start of "
        f"{attrs['eval_episodes']} episodes per seed (ε = 0.02); score: the IQM of the seeds' final returns.",
        f"- CPU: {attrs.get('cpu', 'not recorded')}. The budget printed before the first worker's trials:",
        "",
        "  ```text",
        *[f"  {line}" for line in str(attrs.get("budget", "not recorded")).splitlines()],
        "  ```",
        "",
        f"- Trials: {len(study.trials)} ({', '.join(f'{n} {state}' for state, n in sorted(counts.items()))}); wall time "
        f"from the first trial's start to the last one's end {wall / 60:.1f} min, trials' own time "
        f"{sum(durations) / 60:.1f} min.",
        "",
    ]
    best = best_trial(study)
    if best is None:
        lines += ["No complete trial: nothing to export.", ""]
    else:
        returns = best.user_attrs.get("returns", [])
        curve = [round(value, 2) for value in best.user_attrs.get("iqm_by_evaluation", [])]
        lines += [
            f"## Best trial: {best.number}, score {best.value:.4g}",
            "",
            f"Seeds {best.user_attrs.get('seeds')}, final returns {[round(r, 2) for r in returns]} "
            f"(mean {np.mean(returns):.4g}); IQM at each evaluation {curve}.",
            "",
            "| parameter | value |",
            "|---|---|",
            *[f"| {key} | {_fmt(value)} |" for key, value in best.params.items()],
            "",
        ]
        if exported:
            lines += ["Exported with the entry it started from to [`best.yml`](best.yml).", ""]
    lines += [
        "## Trials",
        "",
        "Every parameter, seed and return: [`trials.csv`](trials.csv).",
        "",
        "| trial | state | score | at step | returns per seed |",
        "|---:|---|---:|---:|---|",
    ]
    for row in trial_rows(study):
        returns = ", ".join(f"{value:.1f}" for value in json.loads(row["returns"]))
        lines.append(f"| {row['number']} | {row['state']} | {_fmt(row['score'])} | {row['timestep']} | {returns} |")
    lines.append("")
    importance = f"Parameter importances (Optuna {optuna.__version__}'s default evaluator)"
    for title, name in (("Optimization history", HISTORY_PNG), (importance, IMPORTANCE_PNG)):
        lines += [f"## {title}", ""]
        if plots is None:
            lines.append("Not made: the plots were skipped (`--no-optim-plots`).")
        elif plots[name] is None:
            lines.append(f"![{title}]({name})")
        else:
            reason = str(plots[name])
            lines.append(reason[0].upper() + reason[1:])
        lines.append("")
    return "\n".join(lines)


def write_report(study: optuna.Study, folder: str | Path, plots: bool = True) -> Path:
    """
    Write the study's ``trials.csv``, plots, ``best.yml`` (if a trial is complete) and ``report.md`` into ``folder``.

    :param study: a fleet study
    :param folder: the report's folder (made if missing)
    :param plots: make the plots
    :return: the folder
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_trials_csv(study, folder / "trials.csv")
    outcome = _plots(study, folder) if plots else None
    exported = best_trial(study) is not None
    if exported:
        export_yaml([study], folder / "best.yml")
    (folder / "report.md").write_text(report_markdown(study, outcome, exported))
    return folder


def _load(storage: str, study_name: str) -> optuna.Study:
    backend: Any = storage
    if storage.endswith(".log"):
        backend = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))  # type: ignore[attr-defined]
    try:
        study = optuna.load_study(study_name=study_name, storage=backend)
    except KeyError:
        names = [summary.study_name for summary in optuna.get_all_study_summaries(backend)]
        raise ZooConfigError(
            f"--study-name {study_name}: no such study in {storage}; its studies: {', '.join(names) or 'none'}"
        ) from None
    if study.user_attrs.get("engine") != "fleet":
        raise ZooConfigError(f"--study-name {study_name}: not a study of train -optimize --engine fleet")
    return study


def main(argv: list[str]) -> int:
    """``study-report``: the report of fleet studies from their storage, and one YAML of their winners."""
    parser = argparse.ArgumentParser(prog="sb3-dbrm-zoo study-report", description=main.__doc__)
    parser.add_argument("--storage", required=True, help="the studies' storage (sqlite:///study.db, a .log journal, ...)")
    parser.add_argument("--study-name", nargs="+", required=True, help="one or more fleet studies in it")
    parser.add_argument("-o", "--out", type=Path, required=True, help="folder: one report folder per study under it")
    parser.add_argument("--export", type=Path, help="one YAML file with every study's best trial (one algorithm)")
    parser.add_argument("--no-optim-plots", action="store_true", help="skip the plots")
    args = parser.parse_args(argv)
    studies = [_load(args.storage, name) for name in args.study_name]
    for study in studies:
        folder = write_report(study, args.out / study.study_name.replace("/", "-"), plots=not args.no_optim_plots)
        print(f"Wrote {folder}")
    if args.export is not None:
        print(f"Wrote {export_yaml(studies, args.export)}")
    return 0
