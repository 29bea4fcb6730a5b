"""
``train -optimize --engine fleet``: Optuna studies whose trials each train a fleet of seeds, end to end through the
zoo command, a few hundred steps a trial; the report, the export, the held-out training and its comparison.
"""

import csv
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from optuna.trial import TrialState

from sb3_dbrm.zoo.cli import main
from sb3_dbrm.zoo.exp_manager import ZooExperimentManager
from sb3_dbrm.zoo.fleet_trials import HELD_OUT_SEEDS, trial_seeds
from sb3_dbrm.zoo.heldout import verdict
from sb3_dbrm.zoo.samplers import (
    SHARED_PARAMS,
    costliest_sample,
    sample_dbrm_params,
    sample_dqn_params,
    sample_pnorm_dbrm_params,
)

REPO = Path(__file__).resolve().parents[1]
SEEDS = 4  # the IQM of 4 values is the mean of the middle 2: not the mean
STEPS = 300
FLEET = (
    f"-optimize --engine fleet --seeds-per-trial {SEEDS} -n {STEPS} --n-evaluations 2 --eval-episodes 3 "
    "--num-threads 1 -params learning_starts:100"
)


def zoo(command: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m sb3_dbrm.zoo COMMAND`` in ``cwd``, as a user would (this checkout's package first)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    return subprocess.run(
        [sys.executable, "-m", "sb3_dbrm.zoo", *shlex.split(command)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def numpy_iqm(values: list[float]) -> float:
    """The interquartile mean by hand: int(n / 4) values cut from each end of the sorted values."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = len(ordered) // 4
    return float(ordered[cut : len(ordered) - cut].mean())


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory) -> Path:
    """Two trials of a DBRM study on CartPole-v1 in SQLite, through the zoo command."""
    cwd = tmp_path_factory.mktemp("fleet_study")
    result = ok(
        zoo(
            f"train --algo dbrm --env CartPole-v1 {FLEET} --n-trials 2 --pruner none --seed 0 "
            "--storage sqlite:///study.db --study-name dbrm-cp",
            cwd,
        )
    )
    (cwd / "first.out").write_text(result.stdout)
    return cwd


def load(cwd: Path, name: str = "dbrm-cp") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{cwd / 'study.db'}")


def test_each_trial_holds_one_return_per_seed_and_scores_their_iqm(study_dir):
    study = load(study_dir)
    trials = study.get_trials(states=(TrialState.COMPLETE,))
    assert [trial.number for trial in trials] == [0, 1]
    for trial in trials:
        attrs = trial.user_attrs
        assert attrs["seeds"] == [10_000 + SEEDS * trial.number + j for j in range(SEEDS)]
        returns = attrs["returns"]
        assert len(returns) == SEEDS and all(8 <= value <= 500 for value in returns)  # CartPole's mean returns
        assert trial.value == pytest.approx(numpy_iqm(returns), abs=1e-12)
        # the pruner saw the IQM of each evaluation after the start, the last the trial's score
        assert attrs["timestep"] == STEPS and len(attrs["iqm_by_evaluation"]) == 2
        assert trial.intermediate_values == {1: attrs["iqm_by_evaluation"][0], 2: trial.value}
    # the trial's own hyperparameters: DBRM's space
    assert {"residual_weight", *SHARED_PARAMS} == set(trials[0].params)
    assert study.user_attrs["seeds_per_trial"] == SEEDS and study.user_attrs["engine"] == "fleet"


def test_the_budget_is_printed_before_the_trials(study_dir):
    out = (study_dir / "first.out").read_text()
    budget = f"Budget: 2 trials (--n-trials, this worker) × {SEEDS} seeds × {STEPS} steps = 2 400 agent-steps"
    assert budget in out
    measured = re.search(
        r"Measured on \S.*, a fleet of 4 learning: (\d[\d ]*) agent-steps/s at the entry's settings, (\d[\d ]*) at "
        r"the search space's costliest \(\[400, 300\] tanh, batch 256, an update every step\)",
        out,
    )
    assert measured is not None, out
    fast, slow = (float(group.replace(" ", "")) for group in measured.groups())
    assert slow < fast  # a 400-300 network on batches of 256 against 64-64 on 32
    expected = re.search(r"Expected: (\d+\.\d) min of training if every trial learns at the entry's rate, (\d+\.\d) min", out)
    assert expected is not None and float(expected.group(1)) <= float(expected.group(2))
    assert out.index("Budget:") < out.index("Best trial: ")


def test_the_report_holds_every_trial_the_plots_and_the_export(study_dir):
    (folder,) = (study_dir / "logs" / "dbrm").glob(f"report_CartPole-v1_2-trials-{STEPS}-tpe-none_fleet-{SEEDS}_*")
    study = load(study_dir)
    with (folder / "trials.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [int(row["number"]) for row in rows] == [0, 1]
    for row, trial in zip(rows, study.trials, strict=True):
        assert json.loads(row["returns"]) == trial.user_attrs["returns"]
        assert float(row["score"]) == pytest.approx(trial.value)
        assert float(row["params_learning_rate"]) == pytest.approx(trial.params["learning_rate"])
    for png in ("optimization_history.png", "param_importances.png"):
        data = (folder / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000
    report = (folder / "report.md").read_text()
    assert "![Optimization history](optimization_history.png)" in report and "sqlite:///study.db" in report
    best = max(study.trials, key=lambda trial: trial.value)
    assert f"## Best trial: {best.number}, score {best.value:.4g}" in report

    text = (folder / "best.yml").read_text()
    assert "#   storage: sqlite:///study.db" in text and "--study-name dbrm-cp" in text
    entry = yaml.safe_load(text)["CartPole-v1"]
    assert entry["n_timesteps"] == STEPS and entry["residual_weight"] == best.params["residual_weight"]
    assert entry["batch_size"] == 2 ** best.params["batch_size_pow"] and entry["learning_starts"] == 100
    # dbrm.yml's entry (the policy and the budget) under the trial's parameters; the rest stays the class default's
    assert "loss" not in entry and entry["policy_kwargs"].startswith("dict(net_arch=")


def test_the_export_trains_with_the_sb3_engine_and_on_the_held_out_seeds(study_dir, tmp_path):
    (best,) = (study_dir / "logs" / "dbrm").glob("report_CartPole-v1_2-trials-*/best.yml")
    ok(zoo(f"train --algo dbrm --env CartPole-v1 -conf {best} -n 150 --eval-freq -1 --num-threads 1 --seed 0", tmp_path))
    assert (tmp_path / "logs" / "dbrm" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()
    out = tmp_path / "heldout.csv"
    ok(
        zoo(
            f"heldout --algo dbrm --env CartPole-v1 -conf {best} --seeds 1000-1002 -n 150 --eval-episodes 2 "
            f"--label tuned --out {out}",
            tmp_path,
        )
    )
    with out.open() as file:
        rows = list(csv.DictReader(file))
    assert [int(row["seed"]) for row in rows] == [1000, 1001, 1002]
    assert {row["conf"] for row in rows} == {"best.yml"} and {row["timesteps"] for row in rows} == {"150"}


def test_a_second_invocation_continues_the_study_and_other_settings_are_refused(study_dir):
    storage = "--storage sqlite:///study.db --study-name dbrm-cp"
    ok(zoo(f"train --algo dbrm --env CartPole-v1 {FLEET} --n-trials 1 --pruner none --seed 1 {storage}", study_dir))
    study = load(study_dir)
    assert [trial.number for trial in study.trials] == [0, 1, 2]
    assert study.trials[2].user_attrs["seeds"] == [10_008, 10_009, 10_010, 10_011]
    assert "--seed 0" in study.user_attrs["command"]  # the first worker's
    other = FLEET.replace(f"--seeds-per-trial {SEEDS}", "--seeds-per-trial 3")
    refused = zoo(f"train --algo dbrm --env CartPole-v1 {other} --n-trials 1 {storage}", study_dir)
    assert refused.returncode == 2
    assert "--seeds-per-trial 3 differs from the study's 4 (study dbrm-cp)" in refused.stderr
    assert len(load(study_dir).trials) == 3


def test_study_report_command_exports_several_studies(study_dir, tmp_path):
    ok(
        zoo(
            f"study-report --storage sqlite:///study.db --study-name dbrm-cp -o {tmp_path} --export {tmp_path / 'x.yml'}",
            study_dir,
        )
    )
    assert (tmp_path / "dbrm-cp" / "report.md").is_file() and (tmp_path / "dbrm-cp" / "trials.csv").is_file()
    assert list(yaml.safe_load((tmp_path / "x.yml").read_text())) == ["CartPole-v1"]
    missing = zoo(f"study-report --storage sqlite:///study.db --study-name nope -o {tmp_path}", study_dir)
    assert missing.returncode == 2 and "--study-name nope: no such study" in missing.stderr and "dbrm-cp" in missing.stderr


def test_a_pruner_that_prunes_stops_the_trials_after_their_first_evaluation(tmp_path, monkeypatch, capsys):
    # every IQM is below the threshold: each trial is pruned at its first report (the last is never pruned)
    monkeypatch.setattr(ZooExperimentManager, "_create_pruner", lambda self, name: optuna.pruners.ThresholdPruner(lower=1e9))
    monkeypatch.chdir(tmp_path)
    argv = f"train --algo dbrm --env CartPole-v1 {FLEET} --n-trials 2 --no-optim-plots --seed 0 --storage sqlite:///p.db"
    assert main([*shlex.split(argv), "--study-name", "pruned", "--optimization-log-path", "evals"]) == 0
    study = optuna.load_study(study_name="pruned", storage="sqlite:///p.db")
    assert [trial.state for trial in study.trials] == [TrialState.PRUNED, TrialState.PRUNED]
    for trial in study.trials:
        returns = trial.user_attrs["returns"]
        assert len(returns) == SEEDS and trial.user_attrs["timestep"] == STEPS // 2
        assert trial.intermediate_values == {1: pytest.approx(numpy_iqm(returns), abs=1e-12)}
    assert "No complete trial (all pruned or failed)" in capsys.readouterr().out
    # each member's evaluations: the one before training and the one the trial was pruned at
    for trial in study.trials:
        for seed, value in zip(trial.user_attrs["seeds"], trial.user_attrs["returns"], strict=True):
            saved = np.load(tmp_path / "evals" / f"trial_{trial.number}" / f"seed_{seed}.npz")
            assert list(saved["timesteps"]) == [0, STEPS // 2] and saved["results"].shape == (2, 3)
            assert saved["results"][-1].mean() == pytest.approx(value)
    (report,) = (tmp_path / "logs" / "dbrm").glob("report_*/report.md")
    text = report.read_text()
    assert "No complete trial: nothing to export." in text and "the plots were skipped (`--no-optim-plots`)" in text
    assert not list(report.parent.glob("best.yml"))


@pytest.mark.parametrize("algo, own", [("dqn", {"target_update_interval"}), ("pnorm_dbrm", {"residual_weight", "p"})])
def test_dqn_and_pnorm_studies(algo, own, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    conf = ["-conf", str(REPO / "hyperparams" / "dqn.yml")] if algo == "dqn" else []
    argv = shlex.split(f"train --algo {algo} --env CartPole-v1 {FLEET} --n-trials 1 --no-optim-plots --seed 0")
    assert main([*argv, *conf]) == 0
    (csv_path,) = (tmp_path / "logs" / algo).glob("report_*/trials.csv")
    with csv_path.open() as file:
        (row,) = list(csv.DictReader(file))
    params = {key.removeprefix("params_") for key in row if key.startswith("params_")}
    assert params == {*SHARED_PARAMS, *own}
    assert row["state"] == "complete" and len(json.loads(row["returns"])) == SEEDS
    assert float(row["score"]) == pytest.approx(numpy_iqm(json.loads(row["returns"])), abs=1e-9)
    exported = yaml.safe_load(next(csv_path.parent.glob("best.yml")).read_text())["CartPole-v1"]
    if algo == "dqn":
        assert exported["tau"] == 1.0 and "residual_weight" not in exported  # the thesis's DQN file under the trial
        assert exported["target_update_interval"] == int(row["params_target_update_interval"])


def test_dqn_searches_dbrm_s_shared_space():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    spaces = {}
    for name, sampler in (("dbrm", sample_dbrm_params), ("pnorm", sample_pnorm_dbrm_params), ("dqn", sample_dqn_params)):
        trial = study.ask()
        sampler(trial, 0, 1, {})
        spaces[name] = trial.distributions
    for name in SHARED_PARAMS:
        assert spaces["dqn"][name] == spaces["dbrm"][name] == spaces["pnorm"][name]
    assert set(spaces["dqn"]) - set(SHARED_PARAMS) == {"target_update_interval"}
    assert set(spaces["dbrm"]) - set(SHARED_PARAMS) == {"residual_weight"}
    costliest = costliest_sample()
    assert costliest["batch_size"] == 2 ** spaces["dbrm"]["batch_size_pow"].high
    assert costliest["policy_kwargs"]["net_arch"] == [400, 300] and "big" in spaces["dbrm"]["net_arch"].choices
    interval = spaces["dqn"]["target_update_interval"]
    assert (interval.low, interval.high, interval.log) == (1, 10_000, True)


def test_trial_seeds_are_disjoint_and_never_held_out():
    for per_trial in (1, 3, 16, 32):
        seen: set[int] = set()
        for number in range(300):
            seeds = trial_seeds(number, per_trial)
            assert len(seeds) == per_trial and seen.isdisjoint(seeds)
            seen.update(seeds)
        assert seen.isdisjoint(HELD_OUT_SEEDS)
    assert tuple(range(1000, 1020)) == HELD_OUT_SEEDS


@pytest.mark.parametrize(
    "args, message",
    [
        ("--engine fleet -optimize --seeds-per-trial 0", "--seeds-per-trial must be an integer >= 1 (got 0)"),
        ("--engine fleet -optimize --seeds-per-trial many", "--seeds-per-trial must be an integer >= 1 (got 'many')"),
        ("--seeds-per-trial 4 -optimize", "--seeds-per-trial sets the seeds of a fleet's trial: it needs --engine fleet"),
        ("--engine gpu -optimize", "--engine must be sb3 or fleet (got 'gpu')"),
        ("--engine fleet", "--engine fleet runs hyperparameter searches (-optimize)"),
        (
            "--engine fleet -optimize --algo ppo",
            "--engine fleet: --algo ppo does not run on the fleet; one of dbrm, pnorm_dbrm",
        ),
        ("--engine fleet -optimize --env Pendulum-v1", "--env Pendulum-v1 has Box(-2.0, 2.0, (1,), float32) actions"),
        ("--engine fleet -optimize --env FrozenLake-v1", "the fleet needs flat Box observations"),
        (
            "--engine fleet -optimize --algo dsbrm --env CartPole-v0",
            "--algo dsbrm draws second samples, which only the batched",
        ),
        ("--engine fleet -optimize -params n_envs:2", "each member steps one env: n_envs must be 1 (got 2)"),
        ("--engine fleet -optimize -params learning_rate:\"'lin_1e-3'\"", "the fleet takes a constant `learning_rate`"),
        ("--engine fleet -optimize -n 300 --n-evaluations 400", "--n-evaluations 400 must be at most the run's 300 steps"),
    ],
)
def test_refused_before_anything_is_written(args, message, tmp_path, capsys):
    argv = ["train", "--env", "CartPole-v1", "--algo", "dbrm", "-f", str(tmp_path / "logs"), *shlex.split(args)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_heldout_report_compares_two_arms(tmp_path, capsys):
    rng = np.random.default_rng(0)
    a, b = rng.normal(100, 5, 20), rng.normal(60, 5, 20)
    path = tmp_path / "heldout.csv"
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["label", "algo", "env", "conf", "seed", "timesteps", "final_return", "train_seconds", "cpu"])
        for label, values in (("tuned_dbrm", a), ("tuned_dqn", b)):
            writer.writerows([label, label, "Acrobot-v1", "x.yml", 1000 + i, 100, v, 1.0, "cpu"] for i, v in enumerate(values))
    assert main(["heldout-report", str(path), "--compare", "tuned_dbrm", "tuned_dqn", "--out", str(tmp_path / "r.md")]) == 0
    text = (tmp_path / "r.md").read_text()
    iqm_a = float(re.search(r"\| Acrobot-v1 \| tuned_dbrm \| 20 \| 100 \| (\S+) \[", text).group(1))
    assert iqm_a == pytest.approx(numpy_iqm(list(a)), rel=1e-3)
    assert f"| {a.mean() - b.mean():+.1f}, p = " in text and "| tuned_dbrm above tuned_dqn |" in text
    assert "| -76.6 |" in text  # rl-zoo3's published tuned DQN beside
    assert main(["heldout-report", str(path), "--compare", "tuned_dqn", "zoo"]) == 2
    assert "--compare: no rows labelled zoo; the CSV has tuned_dbrm, tuned_dqn" in capsys.readouterr().err


def test_verdict_reads_the_ci_of_the_difference():
    from sb3_dbrm.reports.stats import Estimate

    assert verdict(Estimate(5.0, 1.0, 9.0), "A", "B") == "A above B"
    assert verdict(Estimate(-12.34, -20.0, -3.0), "A", "B") == "A below B, by 12.3 (IQM)"
    assert verdict(Estimate(-2.0, -6.0, 1.0), "A", "B") == "no difference shown (the CI covers 0)"


@pytest.mark.parametrize(
    "args, message",
    [
        ("--algo dbrm --env CartPole-v1 -conf missing.yml", "-conf missing.yml: no such file"),
        ("--algo dbrm --env Pendulum-v1", "no entry for Pendulum-v1; its entries: CartPole-v1, Acrobot-v1"),
        ("--algo dbrm --env CartPole-v1 --seeds 1000-x", "--seeds 1000-x: expected integers or ranges such as 1000-1019"),
        ("--algo dbrm --env CartPole-v1 --seeds 3 3", "--seeds must be distinct non-negative integers (got 3 3)"),
        ("--algo dbrm --env CartPole-v1 --eval-episodes 0", "--eval-episodes must be an integer >= 1 (got 0)"),
        ("--algo dbrm --env CartPole-v1 -params x:1", "unrecognized arguments: -params x:1"),
    ],
)
def test_heldout_refusals(args, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:  # argparse's own refusals exit
        sys.exit(main(["heldout", *shlex.split(args), "--out", "h.csv"]))
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "h.csv").exists()
