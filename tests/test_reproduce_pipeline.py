"""
The reproduction around its sweeps, on run folders written here as the sweep runner leaves them (no training):
which runs a report reads, what it says of unfinished sweeps, the settings it states, the plan it prints.
"""

import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.common.evaluation import MonteCarloEvaluation
from sb3_dbrm.experiments import reproduction_runs
from sb3_dbrm.experiments.configs import RunConfig
from sb3_dbrm.experiments.plan import plan
from sb3_dbrm.experiments.plan_table import plan_text
from sb3_dbrm.experiments.profiles import EXPERIMENTS, PLANNED_SEEDS, profile_spec
from sb3_dbrm.experiments.rates import FLEET_OFFLINE_RATE, FLEET_ONLINE_RATE, SB3_ONLINE_RATE, fleet_rate
from sb3_dbrm.experiments.record import Record
from sb3_dbrm.experiments.reproduce import main, reproduce
from sb3_dbrm.experiments.reproduction import Reproduction
from sb3_dbrm.experiments.results import tidy_rows, write_csv
from sb3_dbrm.experiments.runner import SweepReport
from sb3_dbrm.experiments.runs import Outcome, run_folder
from sb3_dbrm.experiments.storage import CONFIG_FILE, DONE_FILE, atomic_write_json


def finish(run: RunConfig, root: Path, final: float = 100.0) -> None:
    """
    Write the folder of a finished run as the sweep runner leaves it, with made-up evaluations and losses.

    :param run: the run
    :param root: the output root (``OUT/runs``)
    :param final: the return of its last evaluation (rising linearly to it; the seed added)
    """
    folder = run_folder(root, run)
    steps = np.linspace(0, run.n_timesteps, run.n_evals).astype(int)
    evaluations = []
    for step in steps:
        mean = final * step / run.n_timesteps + run.seed
        returns = np.full(run.eval_episodes, mean)
        evaluations.append((int(step), MonteCarloEvaluation(returns, np.full(run.eval_episodes, 100), mean, mean, mean)))
    scalars = pd.DataFrame(
        [(step, tag, 1.0 / (1 + step)) for step in steps[1:] for tag in ("train/loss", "train/bellman_residual")],
        columns=["step", "tag", "value"],
    )
    terminations = [int(step) for step in steps[1:]] if run.mode == "online" else None
    rows = tidy_rows(run, evaluations, scalars, terminations, {"action_gap": 0.1, "q0": -50.0, "mc0": -40.0})
    write_csv(rows, folder / "results.csv")
    atomic_write_json(folder / CONFIG_FILE, run.to_dict())
    atomic_write_json(folder / DONE_FILE, {"summary": {}, "seconds": 2.0})


def test_the_report_reads_only_the_runs_of_its_profile(tmp_path):
    # a smoke report written into a folder that also holds a finished seed-9 on-policy run of the thesis profile
    root = tmp_path / "runs"
    for run in profile_spec("onpolicy", "smoke").runs:
        finish(run, root)
    thesis = profile_spec("onpolicy", "thesis").runs
    stranger = next(run for run in thesis if (run.algo, run.env_id, run.seed) == ("dbrm", "CartPole-v1", 9))
    finish(stranger, root, final=-1_000.0)
    assert run_folder(root, stranger).exists()
    job = Reproduction(tmp_path, "smoke", workers=1)
    assert set(job.sweep("onpolicy")["seed"]) == {0, 1}
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1)
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["seed"]) == {0, 1} and len(results) == 2 * 3 * 2 * 3  # algos x envs x seeds x evaluations
    assert "| CartPole-v1 | dbrm | 2 |" in (tmp_path / "REPORT.md").read_text()


def test_the_report_states_the_evaluation_settings_of_the_specs_that_ran(tmp_path):
    for run in profile_spec("onpolicy", "smoke").runs:  # 3 evaluations of 3 episodes each
        finish(run, tmp_path / "runs")
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1)
    header = (tmp_path / "REPORT.md").read_text().split("## Claims", 1)[0]
    assert "Evaluation: 3 episodes\nat ε = 0.02, undiscounted, capped at 1 000 steps, 3 times per run" in header
    assert "a window of 1/2 of the run" in header and "95% bootstrap CI (1 000 resamples" in header
    assert "100 episodes" not in header and "11 times" not in header


def test_the_chain_section_states_the_updates_and_learning_rate_it_ran(tmp_path):
    job = Reproduction(tmp_path, "smoke", workers=1)
    job.chain_updates, job.chain_lr = 7, 0.1
    section = job.section("chain")
    assert job.descriptions["chain"] == "tabular, 7 full-batch updates, learning rate 0.1, γ 0.9"
    assert section.markdown.startswith("Non-exploratory (R-only) data; tabular, 7 full-batch updates, learning rate 0.1")
    assert "\n| 7 | " in section.markdown  # the tables' last row is update 7


def test_a_partly_finished_sweep_says_how_many_runs_are_done_instead_of_verdicts(tmp_path, capsys):
    runs = profile_spec("onpolicy", "smoke").runs  # 2 algos x 3 envs x 2 seeds
    for run in runs[:7]:
        finish(run, tmp_path / "runs")
    assert main(["onpolicy", "chain", "--profile", "smoke", "--out", str(tmp_path), "--report-only"]) == 0
    out = capsys.readouterr().out
    assert "7 of 12 runs done: On-policy (Fig. 4.1) (no verdicts yet)" in out
    assert "reproduced: DBRM drifts on the chain MDP" in out and "L_D(f;f)" not in out
    report = (tmp_path / "REPORT.md").read_text()
    claims = report.split("## Claims", 1)[1].split("\n## ", 1)[0]
    pending = "| On-policy (Fig. 4.1): its claims | | | | | | | | **7 of 12 runs done**: verdicts once every run is done |"
    assert pending in claims
    assert "Q-learning on CartPole" not in claims and "| DBRM drifts on the chain MDP" in claims
    section = report.split("## On-policy (Fig. 4.1)\n", 1)[1].split("\n## ", 1)[0]
    assert section.startswith("\n**7 of 12 runs done**") and "Runs done per sweep: `onpolicy` 7 of 12." in section
    assert "![" not in section and not (tmp_path / "fig4_1_onpolicy.png").exists()
    assert "report only, 7 runs done" in report and "--report-only" in report
    assert "Not in this report: noise, offline, pnorm, drift, factors." in report
    # the finished runs are in results.csv, and nothing was trained
    assert len(pd.read_csv(tmp_path / "results.csv")[["sweep", "run_id"]].drop_duplicates()) == 7
    assert sum(1 for _ in (tmp_path / "runs" / "onpolicy").glob("*/done.json")) == 7


def test_an_experiment_of_several_sweeps_counts_the_runs_of_all(tmp_path):
    for run in profile_spec("onpolicy", "smoke").runs:  # complete: 12 runs
        finish(run, tmp_path / "runs")
    for run in profile_spec("factors", "smoke").runs[:1]:  # 1 of 8; the other factor sweeps' runs not started
        finish(run, tmp_path / "runs")
    (onpolicy, factors) = reproduce(["onpolicy", "factors"], "smoke", tmp_path, workers=1, train=False)
    assert onpolicy.progress is None and onpolicy.claims
    assert factors.progress == "13 of 34 runs done" and not factors.claims and factors.figure is None
    assert (
        "`onpolicy` 12 of 12, `factors_residual_weight` 1 of 8, `factors_timeouts` 0 of 2, `factors_time_limit` 0 of 4,"
        " `factors_exploration` 0 of 4, `factors_deepq_head` 0 of 4"
    ) in factors.markdown


def _plan_row(out: str, sweep: str) -> list[str]:
    (line,) = [line for line in out.splitlines() if re.match(rf"\w+\s+{sweep}\s", line)]
    return re.split(r"\s{2,}", line.strip())


def test_the_command_prints_the_work_left_and_its_expected_time_before_it_starts(tmp_path, capsys):
    runs = profile_spec("onpolicy", "smoke").runs
    for run in runs[:7]:
        finish(run, tmp_path / "runs")
    assert main(["onpolicy", "chain", "--profile", "smoke", "--out", str(tmp_path), "--report-only"]) == 0
    out = capsys.readouterr().out
    assert out.index("Planned compute (fleet engine") < out.index("runs done: On-policy")
    # 5 runs of 300 steps left, updates after the 100 learning steps; no datasets; seconds at the fleet's rate
    experiment, _, done, agent_steps, gradient_steps, datasets, expected = _plan_row(out, "onpolicy")
    assert (experiment, done, agent_steps, gradient_steps, datasets) == ("onpolicy", "7 of 12", "1 500", "1 000", "0")
    assert expected.endswith(" s") and "chain: tabular" in out


def test_the_thesis_plan_counts_the_thesis_compute():
    plans = plan(list(EXPERIMENTS), "thesis", "nowhere", workers=2, engine="fleet")
    assert [p.sweep for p in plans] == [
        "onpolicy",
        "mountaincar_noise",
        "noise_envs",
        "offline",
        "pnorm_offline",
        "factors_residual_weight",
        "factors_timeouts",
        "factors_time_limit",
        "factors_exploration",
        "factors_deepq_head",
    ]
    # 226.2M agent-steps with the datasets' collection at the pilot's 10 on-policy seeds (216.6M before the factor
    # study's hypotheses and β = 0.25, 0.75: 160 runs of 60k steps), less the 30 x 1.875M learning steps of the
    # exploration buffers' collectors: on the fleet engine they start from the off-policy datasets' collectors, which
    # learned the same; and the on-policy seeds the power rule's plan adds (2 arms x 150k steps per seed)
    added = len(PLANNED_SEEDS["onpolicy"]) - 10
    assert plans[0].agent_steps == (10 + added) * 2 * (30_000 + 60_000 + 60_000) and plans[0].n_runs == (10 + added) * 6
    assert sum(p.agent_steps for p in plans) == 226_200_000 - 30 * 1_875_000 + added * 2 * 150_000
    assert sum(p.n_runs for p in plans) == 880 + added * 6
    offline = {p.sweep: p for p in plans}
    assert offline["offline"].n_datasets == offline["pnorm_offline"].n_datasets == 30
    assert len(offline["offline"].fleet_datasets) == 30
    assert offline["pnorm_offline"].gradient_steps == 90 * 2_500_000
    assert offline["pnorm_offline"].agent_steps == 30 * 2_500_000
    # alone, the p-norm study learns its collectors
    (alone,) = plan(["pnorm"], "thesis", "nowhere", workers=2, engine="fleet")
    assert alone.gradient_steps == 90 * 2_500_000 + 30 * (1_875_000 - 1_000)
    assert alone.agent_steps == 30 * (2_500_000 + 1_875_000) and alone.seconds > offline["pnorm_offline"].seconds
    # the same work takes longer one SB3 model per run
    sb3 = plan(list(EXPERIMENTS), "thesis", "nowhere", workers=2, engine="sb3")
    assert sum(p.seconds for p in sb3) > 1.5 * sum(p.seconds for p in plans) > 0
    # on the fleet engine the 10 seeds of a dataset are collected as one fleet: the off-policy sweeps' time is no
    # longer the SB3 collectors' (1.875M learning steps each, one at a time on 2 cores: 30 x 1.875M / 561 / 2)
    by_sweep = {p.sweep: p for p in sb3}
    assert by_sweep["offline"].seconds > 30 * 1_875_000 / SB3_ONLINE_RATE["dqn"] / 2
    assert offline["offline"].seconds < by_sweep["offline"].seconds / 5
    assert offline["pnorm_offline"].seconds < by_sweep["pnorm_offline"].seconds / 5


def test_the_plan_is_scaled_by_the_speed_measured_now():
    from sb3_dbrm.experiments.speed import SPEED_MEMBERS, Speed, measure_speed

    speed = measure_speed(FLEET_OFFLINE_RATE[SPEED_MEMBERS], steps=20, online_reference=FLEET_ONLINE_RATE[SPEED_MEMBERS])
    assert speed.rate > 0 and speed.factor == pytest.approx(speed.rate / FLEET_OFFLINE_RATE[SPEED_MEMBERS])
    assert speed.online_rate > 0 and speed.online_factor == pytest.approx(speed.online_rate / FLEET_ONLINE_RATE[8])
    assert Speed(1.0, 2.0).online_factor == 0.5  # not measured online: the offline factor
    with pytest.raises(ValueError, match="`reference`"):
        measure_speed(0.0)
    with pytest.raises(ValueError, match="`online_reference`"):
        measure_speed(1.0, online_reference=-1.0)
    at_rates = plan(["offline"], "thesis", "nowhere", workers=2, engine="fleet")
    slow = plan(["offline"], "thesis", "nowhere", workers=2, engine="fleet", speed=0.4)
    for fast_plan, slow_plan in zip(at_rates, slow, strict=True):
        assert slow_plan.seconds == pytest.approx(fast_plan.seconds / 0.4)
        assert slow_plan.agent_steps == fast_plan.agent_steps
    text = plan_text(slow, ["offline"], 2, "fleet", Speed(2_475.0, 6_187.0))
    assert "times 0.40 offline, this machine's speed now" in text
    assert "2,475 updates/s offline just now against 6,187 then" in text
    # online learning and collecting scaled by the online factor, offline training by the offline one: the
    # off-policy comparison has both
    both = plan(["offline"], "thesis", "nowhere", workers=2, engine="fleet", speed=1.0, online_speed=0.4)[-1]
    assert both.sweep == at_rates[-1].sweep == slow[-1].sweep == "offline"
    assert at_rates[-1].seconds < both.seconds < slow[-1].seconds
    text = plan_text([both], ["offline"], 2, "fleet", Speed(6_187.0, 6_187.0, 1_805.0, 4_512.0))
    assert "times 1.00 offline and 0.40 online (1,805 agent-steps/s learning against 4,512)" in text
    assert '"Fleet throughput"); evaluations and the load' in plan_text(at_rates, ["offline"], 2, "fleet")


def test_fleet_rates_are_the_measured_ones_at_measured_sizes_and_between_them_else():
    for size, rate in FLEET_ONLINE_RATE.items():
        assert fleet_rate(FLEET_ONLINE_RATE, size) == pytest.approx(rate)
    assert FLEET_ONLINE_RATE[8] < fleet_rate(FLEET_ONLINE_RATE, 20) < FLEET_ONLINE_RATE[32]
    assert fleet_rate(FLEET_ONLINE_RATE, 1_000) == pytest.approx(FLEET_ONLINE_RATE[128])


def _fake_sweeps(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Replace the sweep runner by one that finishes each run at once, as the real one reports them."""
    sweeps = []

    def run_sweeps(specs, root, *args, display=None, on_outcome=None, **kwargs):
        assert display is not None  # the reproduction's bars, which the sweeps' own bars join
        reports = []
        for spec in specs:
            sweeps.append(spec.name)
            for run in spec.runs:
                if not (run_folder(root, run) / DONE_FILE).exists():
                    finish(run, root)
                    on_outcome(spec.name, Outcome("run", run.run_id, "done"))
            reports.append(SweepReport([], 0, root / spec.name / "results.csv"))
        return reports

    monkeypatch.setattr(reproduction_runs, "run_sweeps", run_sweeps)
    return sweeps


def test_a_progress_bar_per_experiment_counts_its_runs_done(tmp_path, monkeypatch, capsys):
    sweeps = _fake_sweeps(monkeypatch)
    for run in profile_spec("onpolicy", "smoke").runs[:5]:
        finish(run, tmp_path / "runs")
    assert main(["onpolicy", "factors", "--profile", "smoke", "--out", str(tmp_path)]) == 0
    assert sweeps == [
        "onpolicy",
        "factors_residual_weight",
        "factors_timeouts",
        "factors_time_limit",
        "factors_exploration",
        "factors_deepq_head",
    ]
    err = capsys.readouterr().err
    # not a terminal: the bars are drawn once, at the end: every run of each experiment done
    assert re.search(r"onpolicy +━+ 12/12 runs", err) and re.search(r"factors +━+ 34/34 runs", err), err
    report = (tmp_path / "REPORT.md").read_text()
    assert "runs done" not in report.split("## Claims", 1)[1]  # every section complete


def test_no_progress_shows_no_bars(tmp_path, monkeypatch, capsys):
    _fake_sweeps(monkeypatch)
    assert main(["onpolicy", "--profile", "smoke", "--out", str(tmp_path), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "Planned compute" in captured.out


# ---- the record: results.csv and the files beside it stand in for run folders that are gone --------------------


def test_the_record_stands_in_for_run_folders_that_are_gone(tmp_path):
    # a report from finished folders, then the folders deleted (a fresh clone has only the committed files)
    for run in profile_spec("onpolicy", "smoke").runs:
        finish(run, tmp_path / "runs")
    (first,) = reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    runs = pd.read_csv(tmp_path / "runs.csv")
    assert len(runs) == 12 and runs["seconds"].eq(2.0).all()
    shutil.rmtree(tmp_path / "runs")
    (again,) = reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    assert again.progress is None and [c.evidence for c in again.verdicts] == [c.evidence for c in first.verdicts]
    report = (tmp_path / "REPORT.md").read_text()
    assert "report only, 12 runs done (12 from results.csv) | 0.0 | 0.4 |" in report
    assert len(pd.read_csv(tmp_path / "results.csv")) == 12 * 3


def test_recorded_runs_are_not_trained_again(tmp_path, monkeypatch):
    runs = profile_spec("onpolicy", "smoke").runs
    for run in runs[:5]:
        finish(run, tmp_path / "runs")
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    shutil.rmtree(tmp_path / "runs")
    trained = []

    def run_sweeps(specs, root, *args, **kwargs):
        (spec,) = specs
        trained.extend(run.run_id for run in spec.runs)
        for run in spec.runs:
            finish(run, root)
        return [SweepReport([], 0, root / spec.name / "results.csv")]

    monkeypatch.setattr(reproduction_runs, "run_sweeps", run_sweeps)
    (section,) = reproduce(["onpolicy"], "smoke", tmp_path, workers=1, progress=False)
    assert trained == [run.run_id for run in runs[5:]] and section.progress is None
    assert "5 runs reused (5 from results.csv)" in (tmp_path / "REPORT.md").read_text()


def test_the_record_is_written_as_each_task_ends(tmp_path, monkeypatch):
    # a sitting can end without warning, run folder and all: results.csv holds every run finished by then
    runs = profile_spec("onpolicy", "smoke").runs
    recorded = []

    def run_sweeps(specs, root, *args, on_task=None, **kwargs):
        (spec,) = specs
        for start in range(0, len(spec.runs), 4):  # three "fleets" of 4 runs
            for run in spec.runs[start : start + 4]:
                finish(run, root)
            on_task(spec.name)
            recorded.append(sorted(set(pd.read_csv(tmp_path / "results.csv")["run_id"])))
        return [SweepReport([], 0, root / spec.name / "results.csv")]

    monkeypatch.setattr(reproduction_runs, "run_sweeps", run_sweeps)
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1, progress=False)
    assert recorded == [sorted(run.run_id for run in runs[:end]) for end in (4, 8, 12)]


def test_the_drift_section_waits_only_for_the_runs_it_reads(tmp_path):
    # the DBRM agents of Acrobot, on- and off-policy: the off-policy sweep's other envs and DQN need not be done
    for run in profile_spec("onpolicy", "smoke").runs:
        finish(run, tmp_path / "runs")
    offline = profile_spec("offline", "smoke").runs
    drift_runs = [run for run in offline if run.env_id == "Acrobot-v1" and run.algo == "dbrm"]
    for run in drift_runs[:-1]:
        finish(run, tmp_path / "runs")
    job = Reproduction(tmp_path, "smoke", workers=1, train=False)
    section = job.incomplete("drift")  # counted: the 2 seeds' Acrobot DBRM runs of each sweep
    assert len(drift_runs) == 2 and section.progress == "3 of 4 runs done"
    finish(drift_runs[-1], tmp_path / "runs")
    job = Reproduction(tmp_path, "smoke", workers=1, train=False)
    assert job.incomplete("drift") is None
    # the off-policy section reads all its runs, and the on-policy ones (12) it compares with
    assert job.incomplete("offline").progress == f"{12 + len(drift_runs)} of {12 + len(offline)} runs done"


def test_the_record_writes_counts_as_integers_beside_offline_runs(tmp_path):
    # the offline runs' empty terminations must not turn the online runs' counts into floats (a rewrite of every row)
    for name in ("onpolicy", "offline"):
        for run in profile_spec(name, "smoke").runs[:1]:
            finish(run, tmp_path / "runs")
    reproduce(["onpolicy", "offline"], "smoke", tmp_path, workers=1, train=False)
    lines = (tmp_path / "results.csv").read_text().splitlines()
    column = lines[0].split(",").index("terminations")
    counts = {line.split(",")[0]: line.split(",")[column] for line in lines[2:]}
    assert counts["onpolicy"].isdigit() and counts["offline"] == ""


def test_a_run_of_another_length_in_the_record_is_not_finished(tmp_path):
    spec = profile_spec("onpolicy", "smoke")
    for run in spec.runs:
        finish(run, tmp_path / "runs")
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    record = Record.read(tmp_path)
    assert record.finished(spec) == {run.run_id for run in spec.runs}
    longer = replace(spec, runs=[replace(run, n_timesteps=2 * run.n_timesteps) for run in spec.runs])
    fewer = replace(spec, runs=[replace(run, n_evals=run.n_evals + 1) for run in spec.runs])
    assert record.finished(longer) == set() and record.finished(fewer) == set()


def test_a_report_of_some_experiments_keeps_the_recorded_rows_of_the_others(tmp_path):
    for run in profile_spec("onpolicy", "smoke").runs:
        finish(run, tmp_path / "runs")
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    shutil.rmtree(tmp_path / "runs")
    reproduce(["chain"], "smoke", tmp_path, workers=1, train=False)
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy"} and len(results) == 12 * 3
    assert len(pd.read_csv(tmp_path / "runs.csv")) == 12


def _noise_record(tmp_path: Path) -> pd.DataFrame:
    """Finish the smoke noise sweeps' runs and record them, then delete their folders; their (sweep, run_id)."""
    for name in ("noise", "noise_envs"):
        for run in profile_spec(name, "smoke").runs:
            finish(run, tmp_path / "runs", final=-100.0 if run.env_id == "MountainCar-v0" else 100.0)
    job = Reproduction(tmp_path, "smoke", workers=1, train=False)
    job.sweep("noise"), job.sweep("noise_envs")
    job.write_record()
    shutil.rmtree(tmp_path / "runs")
    return pd.read_csv(tmp_path / "results.csv")[["sweep", "run_id"]].drop_duplicates()


def test_the_noise_section_without_recorded_bias_terms_or_models_says_so(tmp_path):
    keys = _noise_record(tmp_path)
    (section,) = reproduce(["noise"], "smoke", tmp_path, workers=1, train=False)
    assert section.progress == f"0 of {len(keys)} bias terms done" and not section.claims
    assert "need their models: run without --report-only" in section.markdown


def test_the_noise_section_reads_recorded_bias_terms(tmp_path):
    keys = _noise_record(tmp_path)
    write_csv(keys.assign(bias_term=0.5, epsilon_dtmn=0.25), tmp_path / "bias_terms.csv")
    (section,) = reproduce(["noise"], "smoke", tmp_path, workers=1, train=False)
    assert section.progress is None and section.claims
    assert "| 0.5 [0.5, 0.5] | 0.25 |" in section.markdown
    assert len(pd.read_csv(tmp_path / "bias_terms.csv")) == len(keys)  # written back whole


def test_a_recorded_run_trained_again_for_its_model_is_checked_against_its_record(tmp_path, monkeypatch):
    spec = profile_spec("onpolicy", "smoke")
    for run in spec.runs:
        finish(run, tmp_path / "runs")
    reproduce(["onpolicy"], "smoke", tmp_path, workers=1, train=False)
    shutil.rmtree(tmp_path / "runs")
    job = Reproduction(tmp_path, "smoke", workers=1)

    def train(names, subs, advance=True):  # the same evaluations for seed 0, others for seed 1
        (sub,) = subs
        for run in sub.runs:
            finish(run, job.root, final=100.0 if run.seed == 0 else 55.0)
        return [SweepReport([], 0, job.root / sub.name / "results.csv")]

    monkeypatch.setattr(job, "_train", train)
    frame = job.sweep("onpolicy")
    assert len(frame) == 12 * 3 and job.done["onpolicy"] == (12, 12)
    wanted = {run.run_id for run in spec.runs if run.algo == "dbrm" and run.env_id == "Acrobot-v1"}
    assert job.with_models("onpolicy", wanted)
    assert all((run_folder(job.root, run) / DONE_FILE).exists() == (run.run_id in wanted) for run in spec.runs)
    assert job.mismatches == [("onpolicy", run.run_id) for run in spec.runs if run.run_id in wanted and run.seed == 1]
    assert job.done["onpolicy"] == (12, 12) and len(job.frames["onpolicy"]) == 12 * 3
    # without training, a model that is gone is reported as such
    report_only = Reproduction(tmp_path, "smoke", workers=1, train=False)
    report_only.sweep("onpolicy")
    assert report_only.with_models("onpolicy", wanted) and not report_only.with_models("onpolicy", {spec.runs[0].run_id})


def test_the_pnorm_section_says_what_it_covers_of_the_thesis_before_and_after_its_runs(tmp_path):
    from sb3_dbrm.reports.pnorm import pnorm_scope

    text = pnorm_scope(2_500_000, 90, 30)
    assert "90 runs are 2 500 000 gradient steps long, the length of the thesis's Fig. B.1" in text
    assert "30 more runs of 10 000 000 steps here, 300M gradient steps" in text and "(225M)" in text
    short = pnorm_scope(300, 6, 2)
    assert "6 runs are 300 gradient steps long, where the thesis's Fig. B.1 (p = 2, 6 and 10) is 2 500 000" in short
    # the unfinished section says it from the spec that will run: smoke, Acrobot, p = 2, 6, 10, seeds 0 and 1
    section = Reproduction(tmp_path, "smoke", workers=1, train=False).section("pnorm")
    assert section.progress == "0 of 6 runs done"
    assert "6 runs are 300 gradient steps long" in section.markdown and "2 more runs of 10 000 000" in section.markdown


def test_the_plan_counts_what_the_fleets_checkpoints_hold(tmp_path):
    from sb3_dbrm.experiments.fleet_datasets import group_datasets
    from sb3_dbrm.experiments.fleet_runs import group_runs
    from sb3_dbrm.experiments.plan import plan_sweep
    from sb3_dbrm.fleet.progress import write_progress

    spec, root = profile_spec("offline", "smoke"), tmp_path / "runs"
    fresh = plan_sweep("offline", spec, root, 2, "fleet")
    # CartPole's 2 collectors halfway through their 300 learning steps, and one fleet of 2 runs a third of the way
    collection = group_datasets(spec.datasets, spec.name)[0]
    runs = group_runs(spec.runs)[0]
    assert collection.datasets[0].n_steps == 300 and runs.runs[0].n_timesteps == 300 and len(runs.runs) == 2
    for group, phase, done, total in ((collection, "online", 150, 300), (runs, "offline", 100, 300)):
        group.checkpoint_dir(root).mkdir(parents=True)
        write_progress(group.checkpoint_dir(root), phase, done, total)
    resumed = plan_sweep("offline", spec, root, 2, "fleet")
    assert resumed.resumed == 2
    assert resumed.agent_steps == fresh.agent_steps - 2 * 150
    # the collectors update from learning_starts on, every step
    learning_starts = collection.datasets[0].hyperparams["learning_starts"]
    assert 0 < learning_starts < 150
    assert resumed.gradient_steps == fresh.gradient_steps - 2 * (150 - learning_starts) - 2 * 100
    assert resumed.seconds < fresh.seconds
    assert "2 fleets resume from their checkpoints" in plan_text([resumed], ["offline"], 2, "fleet")
    # a checkpoint of another length (another collection or run, which the fleet refuses to resume) counts nothing
    write_progress(collection.checkpoint_dir(root), "online", 150, 1_000)
    write_progress(runs.checkpoint_dir(root), "offline", 100, 1_000)
    assert plan_sweep("offline", spec, root, 2, "fleet") == fresh


def test_the_plan_of_a_collection_in_its_acting_phase_counts_its_learning_done(tmp_path):
    from sb3_dbrm.experiments.fleet_datasets import group_datasets
    from sb3_dbrm.experiments.plan import online_updates, plan_sweep
    from sb3_dbrm.fleet.progress import write_progress

    spec, root = profile_spec("pnorm", "smoke"), tmp_path / "runs"
    (group,) = group_datasets(spec.datasets, spec.name)
    first, k = group.datasets[0], len(group.datasets)
    assert first.policy == "trained" and k == 2
    fresh = plan_sweep("pnorm", spec, root, 2, "fleet")  # no source: its collectors learn, then act
    group.checkpoint_dir(root).mkdir(parents=True)
    write_progress(group.checkpoint_dir(root), "acting", 120, first.n_steps)
    acting = plan_sweep("pnorm", spec, root, 2, "fleet")
    assert acting.agent_steps == fresh.agent_steps - k * (first.train_timesteps + 120)
    assert acting.gradient_steps == fresh.gradient_steps - k * online_updates(first, first.train_timesteps)
    assert acting.seconds < fresh.seconds and acting.resumed == 1


def test_the_planned_time_is_the_runners_schedule():
    from sb3_dbrm.experiments.tasks import PlannedTask, schedule

    def training(seconds: float, size: int, number: int, *needs: str) -> PlannedTask:
        return PlannedTask(seconds, (1, -size, number), frozenset(needs))

    # three fleets of an hour on two workers: the third runs alone (an even split would say 1.5 hours)
    assert max(schedule([training(3600.0, 1, i) for i in range(3)], 2)) == 7200.0
    assert max(schedule([training(3600.0, 1, i) for i in range(3)], 3)) == 3600.0
    # the collections first; a training waits for its collection; of those ready, the largest first
    tasks = [
        PlannedTask(500.0, (0, -1, 0), settles=frozenset({"a"})),
        PlannedTask(100.0, (0, -1, 1), settles=frozenset({"b"})),
        training(50.0, 5, 2, "a"),
        training(300.0, 30, 3, "b"),
        training(10.0, 1, 4),  # needs nothing, but smaller than b's training, ready with it at 100
    ]
    # 0-500 a; 0-100 b, 100-400 b's training, 400-410 the free run; 500-550 a's
    assert schedule(tasks, 2) == [500.0, 100.0, 550.0, 400.0, 410.0]
    assert max(schedule(tasks, 1)) == 500 + 100 + 300 + 10 + 50
    # a dataset no task collects is there already
    assert schedule([training(5.0, 1, 0, "elsewhere")], 1) == [5.0]
    assert schedule([], 2) == []


def test_the_sweeps_of_an_invocation_are_planned_together():
    plans = {p.sweep: p for p in plan(["offline", "pnorm"], "thesis", "nowhere", workers=2, engine="fleet")}
    offline, pnorm = plans["offline"], plans["pnorm_offline"]
    # the p-norm study's collections start from the off-policy ones' collectors: they wait for them
    collections = [task for task in pnorm.tasks if task.settles]
    assert len(collections) == 3 and all(task.needs and task.needs <= set(offline.fleet_datasets) for task in collections)
    # together they end sooner than one after the other: each fills the worker the other's last fleet leaves idle
    together = max(p.finish for p in plans.values())
    assert max(offline.seconds, pnorm.seconds) < together < 0.95 * (offline.seconds + pnorm.seconds)
    assert "done after" in plan_text(list(plans.values()), ["offline", "pnorm"], 2, "fleet")


# ---- --env: a section finished environment by environment ------------------------------------------------------


def test_env_trains_only_the_runs_of_its_environments(tmp_path, monkeypatch, capsys):
    # a sitting too short for a section trains one env's runs; the report counts every run of the section
    _fake_sweeps(monkeypatch)
    runs = profile_spec("onpolicy", "smoke").runs  # 2 algos x 3 envs x 2 seeds
    out_folder = str(tmp_path)
    assert main(["onpolicy", "--profile", "smoke", "--out", out_folder, "--env", "Acrobot-v1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert _plan_row(out, "onpolicy")[2] == "0 of 4" and "--env: only the runs of Acrobot-v1 are planned" in out
    trained = {path.parent.name for path in (tmp_path / "runs" / "onpolicy").glob("*/done.json")}
    assert trained == {run.run_id for run in runs if run.env_id == "Acrobot-v1"}
    assert "4 of 12 runs done: On-policy (Fig. 4.1) (no verdicts yet)" in out
    assert "--env Acrobot-v1`" in (tmp_path / "REPORT.md").read_text()
    # the other two envs in the next sitting: the section is complete, its verdicts given
    argv = ["onpolicy", "--profile", "smoke", "--out", out_folder, "--env", "CartPole-v1", "--env", "MountainCar-v0"]
    assert main([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert _plan_row(out, "onpolicy")[2] == "0 of 8" and "runs done: On-policy" not in out
    assert len(list((tmp_path / "runs" / "onpolicy").glob("*/done.json"))) == 12


def test_env_plans_only_the_datasets_of_its_environments(tmp_path):
    spec = profile_spec("offline", "smoke")
    full = {p.sweep: p for p in plan(["offline"], "smoke", tmp_path, 1, "fleet")}["offline"]
    envs = {dataset.env_id for dataset in spec.datasets}
    assert len(envs) > 1
    for env_id in envs:
        cut = {p.sweep: p for p in plan(["offline"], "smoke", tmp_path, 1, "fleet", envs=[env_id])}["offline"]
        assert cut.n_runs == sum(run.env_id == env_id for run in spec.runs) < full.n_runs
        assert cut.n_datasets == sum(dataset.env_id == env_id for dataset in spec.datasets) < full.n_datasets


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--env", "Pendulum-v1"], "argument --env: Pendulum-v1 is not an environment of onpolicy (choose from CartPole-v1,"),
        (["--env", "CartPole-v1", "--report-only"], "--env picks the runs to train, and --report-only trains nothing"),
    ],
)
def test_a_bad_env_is_refused_before_anything_runs(extra, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as error:
        main(["onpolicy", "--profile", "smoke", "--out", str(tmp_path / "out"), *extra])
    assert error.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out" / "REPORT.md").exists() and not (tmp_path / "out" / "runs").exists()
