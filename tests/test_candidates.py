"""The semi-gradient candidates (docs/candidates.md): their profiles, the runs they reuse, the chain MDP at β = 0, and
the table and fit of the candidates' report on verdicts whose outcome is known."""

import json

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.envs.chain import initial_q_table, non_exploratory_dataset, tabular_updates
from sb3_dbrm.experiments.profiles import SEMIGRADIENT_PROFILES, base_profile, profile_spec
from sb3_dbrm.experiments.record import RESULTS_FILE, RUNS_FILE
from sb3_dbrm.experiments.reproduce import main
from sb3_dbrm.experiments.reuse import identical_runs, reuse_record
from sb3_dbrm.reports.candidates import (
    CHAIN_CLAIM,
    NOT_RUN,
    Candidate,
    candidates_frame,
    fit_frame,
    shared_claims,
    write_candidates_report,
)
from sb3_dbrm.reports.chain import chain_verdict, run_chain
from sb3_dbrm.reports.claims import NOT_REPRODUCED, REPRODUCED

SWEEPS = ["onpolicy", "noise", "noise_envs", "offline", "pnorm"]


@pytest.mark.parametrize("profile", list(SEMIGRADIENT_PROFILES))
def test_a_semigradient_profile_is_its_base_but_for_dbrm_and_the_pnorm_at_beta_zero(profile):
    for name in SWEEPS:
        base = {run.run_id: run for run in profile_spec(name, base_profile(profile)).runs}
        runs = profile_spec(name, profile).runs
        assert {run.run_id for run in runs} == set(base)
        for run in runs:
            if run.algo in ("dbrm", "pnorm_dbrm"):
                assert run.hyperparams["residual_weight"] == 0.0
                # nothing else: the base's hyperparameters with β = 0 added
                assert {**base[run.run_id].hyperparams, "residual_weight": 0.0} == run.hyperparams
                assert "residual_weight" not in base[run.run_id].hyperparams
            else:
                assert run == base[run.run_id], (name, run.run_id)


def test_the_factor_study_is_not_a_candidates_experiment(capsys):
    with pytest.raises(SystemExit) as error:
        main(["factors", "--profile", "semigradient_smoke", "--report-only"])
    assert error.value.code == 2
    assert "factors is not an experiment of profile semigradient_smoke" in capsys.readouterr().err


def test_reuse_from_is_for_a_semigradient_profile_and_a_reproductions_folder(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["onpolicy", "--profile", "smoke", "--reuse-from", str(tmp_path), "--report-only"])
    assert "for a semi-gradient profile" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["onpolicy", "--profile", "semigradient_smoke", "--reuse-from", str(tmp_path), "--report-only"])
    assert "has no results.csv" in capsys.readouterr().err


def _rows(sweep: str, run_id: str, algo: str, steps: list[int], value: float) -> list[dict]:
    return [
        dict(
            sweep=sweep,
            mode="online",
            run_id=run_id,
            algo=algo,
            env="CartPole-v1",
            noise_level=0.0,
            seed=0,
            timestep=step,
            mc_return=value,
            ci_low=value,
            ci_high=value,
            ep_length=10.0,
            n_episodes=3,
            loss=0.1,
            bellman_residual=0.1,
        )
        for step in steps
    ]


def test_reuse_copies_only_the_finished_runs_whose_configuration_is_the_same(tmp_path):
    source, out = tmp_path / "smoke", tmp_path / "semigradient_smoke"
    source.mkdir()
    out.mkdir()
    spec = profile_spec("onpolicy", "smoke")
    steps = [int(step) for step in np.linspace(0, spec.runs[0].n_timesteps, spec.runs[0].n_evals)]
    by_id = {run.run_id: run for run in spec.runs}
    dqn = sorted(run_id for run_id, run in by_id.items() if run.algo == "dqn")
    dbrm = sorted(run_id for run_id, run in by_id.items() if run.algo == "dbrm")
    rows = [row for run_id in dqn[1:] for row in _rows("onpolicy", run_id, "dqn", steps, 100.0)]
    rows += _rows("onpolicy", dqn[0], "dqn", steps[:-1], 50.0)  # not finished: an evaluation is missing
    rows += [row for run_id in dbrm for row in _rows("onpolicy", run_id, "dbrm", steps, 10.0)]  # another β
    pd.DataFrame(rows).to_csv(source / RESULTS_FILE, index=False)
    pd.DataFrame([{"sweep": "onpolicy", "run_id": run_id, "seconds": 1.5} for run_id in by_id]).to_csv(
        source / RUNS_FILE, index=False
    )
    # one run this folder has already, with rows of its own: kept, not replaced
    pd.DataFrame(_rows("onpolicy", dqn[-1], "dqn", steps, 7.0)).to_csv(out / RESULTS_FILE, index=False)

    assert {run.run_id for run in identical_runs(["onpolicy"], "semigradient_smoke", "smoke")["onpolicy"]} == set(dqn)
    assert reuse_record(source, out, ["onpolicy"], "semigradient_smoke", "smoke") == len(dqn) - 2
    copied = pd.read_csv(out / RESULTS_FILE)
    returns = copied.groupby("run_id")["mc_return"].agg(["first", "size"])
    assert set(returns.index) == set(dqn[1:])
    assert returns.loc[dqn[-1], "first"] == 7.0
    assert (returns.loc[dqn[1:-1], "first"] == 100.0).all() and (returns["size"] == len(steps)).all()
    assert set(pd.read_csv(out / RUNS_FILE)["run_id"]) == set(dqn[1:-1])
    # a second time, nothing new to copy
    assert reuse_record(source, out, ["onpolicy"], "semigradient_smoke", "smoke") == 0


def test_the_chain_at_beta_zero_is_q_learning_and_does_not_drift():
    dataset, q0 = non_exploratory_dataset(), initial_q_table()
    semigradient = tabular_updates(q0, dataset, n_iters=60, method="dbrm", residual_weight=0.0)
    np.testing.assert_array_equal(semigradient, tabular_updates(q0, dataset, n_iters=60, method="q_learning"))
    assert not np.array_equal(semigradient, tabular_updates(q0, dataset, n_iters=60, method="dbrm"))
    assert chain_verdict(run_chain(residual_weight=0.0)).verdict == NOT_REPRODUCED
    assert chain_verdict(run_chain()).verdict == REPRODUCED
    assert "β = 0" in run_chain(residual_weight=0.0).describe()


A, B = "DBRM compares favorably to Q-learning on Acrobot-v1 on-policy", "DBRM breaks down off-policy on Acrobot"
C = "DBRM degrades with noise faster than Q-learning (MountainCar, noise 0 to 0.4)"
SECTIONS = {
    A: "On-policy (Fig. 4.1)",
    B: "Off-policy (Fig. 4.3)",
    C: "Noise sweep (Fig. 4.2)",
    CHAIN_CLAIM: "Chain MDP (Fig. 4.4)",
}


def _claims(folder, verdicts: dict[str, str], pending: dict[str, str] | None = None) -> None:
    folder.mkdir()
    rows = [
        dict(
            section=SECTIONS[claim],
            claim=claim,
            part="",
            family="— (exact)" if claim == CHAIN_CLAIM else "thesis",
            verdict=verdict,
            label=verdict if verdict != "underpowered" else "underpowered at n = 10 (needs 99)",
            n="10, 10",
            n_required=99,
        )
        for claim, verdict in verdicts.items()
    ]
    rows.append(
        dict(section="Factor study", claim="(factor study) x", part="", family="factors", verdict=REPRODUCED, label="")
    )
    pd.DataFrame(rows).to_csv(folder / "claims.csv", index=False)
    sections = [{"section": SECTIONS[claim], "progress": ""} for claim in verdicts]
    sections += [{"section": section, "progress": text} for section, text in (pending or {}).items()]
    pd.DataFrame(sections).to_csv(folder / "sections.csv", index=False)


def test_the_table_and_the_fit_follow_the_rule(tmp_path):
    _claims(tmp_path / "one", {A: NOT_REPRODUCED, B: REPRODUCED, C: "underpowered", CHAIN_CLAIM: REPRODUCED})
    _claims(tmp_path / "zero", {A: REPRODUCED, B: REPRODUCED, C: NOT_REPRODUCED, CHAIN_CLAIM: NOT_REPRODUCED})
    _claims(tmp_path / "half", {A: REPRODUCED}, pending={SECTIONS[B]: "3 of 60 runs done", SECTIONS[C]: "0 of 9 runs done"})
    candidates = (
        Candidate("one", "β = 1", tmp_path / "one"),
        Candidate("zero", "β = 0", tmp_path / "zero"),
        Candidate("half", "β = 0, half run", tmp_path / "half"),
        Candidate("none", "never run", tmp_path / "none"),
    )
    table = candidates_frame(candidates).set_index("claim")
    assert "(factor study) x" not in table.index  # not the thesis's claim
    assert table.loc[C, "one"] == "underpowered at n = 10 (needs 99)"
    assert table.loc[B, "half"] == "3 of 60 runs done" and table.loc[CHAIN_CLAIM, "half"] == NOT_RUN
    assert (table["none"] == NOT_RUN).all()
    fit = fit_frame(candidates_frame(candidates), ["one", "zero", "half", "none"]).set_index("candidate")
    # the chain MDP is not counted: one 1 - 1 = 0, zero 2 - 1 = 1
    assert fit.loc["one", ["claims", "reproduced", "not_reproduced", "undecided", "pending", "score"]].tolist() == [
        3,
        1,
        1,
        1,
        0,
        0,
    ]
    assert fit.loc["zero", ["reproduced", "not_reproduced", "score"]].tolist() == [2, 1, 1]
    assert fit.loc["half", "pending"] == 2 and fit.loc["none", "pending"] == 3

    write_candidates_report(tmp_path / "report", candidates)
    report = (tmp_path / "report" / "REPORT.md").read_text()
    conclusion = report.split("## Conclusion")[1].split("##")[0]
    assert "the best fit is `zero` (β = 0): 2 of 3 claims reproduced, 1 not reproduced" in conclusion
    # what separates them: A (reproduced under zero, not under one); C is underpowered under one, so it does not
    assert f"the claims decided one way under each: “{A}”." in conclusion
    assert "no candidate with every run done fits every claim" in conclusion
    assert "Not yet comparable: `half` (2 claims waiting for runs), `none` (3 claims waiting for runs)" in conclusion
    assert "an inference" in conclusion
    saved = pd.read_csv(tmp_path / "report" / "fit.csv")
    assert saved["score"].tolist() == [0, 1, 1, 0]
    assert json.loads(pd.read_csv(tmp_path / "report" / "candidates.csv").to_json(orient="records"))[0]["claim"] == A


def test_a_tie_is_said_to_be_one(tmp_path):
    _claims(tmp_path / "a", {A: REPRODUCED, B: NOT_REPRODUCED})
    _claims(tmp_path / "b", {A: NOT_REPRODUCED, B: REPRODUCED})
    candidates = (Candidate("a", "first", tmp_path / "a"), Candidate("b", "second", tmp_path / "b"))
    write_candidates_report(tmp_path / "report", candidates)
    assert "no one fits best" in (tmp_path / "report" / "REPORT.md").read_text()


def test_before_every_run_is_done_the_shared_claims_are_compared_apart_from_the_rule(tmp_path):
    _claims(tmp_path / "one", {A: NOT_REPRODUCED, B: REPRODUCED, C: "underpowered"})
    _claims(tmp_path / "half", {A: REPRODUCED}, pending={SECTIONS[B]: "3 of 60 runs done", SECTIONS[C]: "0 of 9 runs done"})
    candidates = (
        Candidate("one", "β = 1", tmp_path / "one"),
        Candidate("half", "β = 0, half run", tmp_path / "half"),
        Candidate("none", "never run", tmp_path / "none"),
    )
    shared, present = shared_claims(candidates_frame(candidates), ["one", "half", "none"])
    assert present == ["one", "half"] and shared["claim"].tolist() == [A]
    write_candidates_report(tmp_path / "report", candidates)
    report = (tmp_path / "report" / "REPORT.md").read_text()
    section = report.split("### Before every run is done")[1].split("## Every claim")[0]
    assert "Not the rule's fit" in section
    assert "| `one` | 1 | 0 | 1 | 0 | -1 |" in section and "| `half` | 1 | 1 | 0 | 0 | 1 |" in section
    # the rule itself waits: only `one` has every run done
    assert "Only `one` has every run done, so the rule compares no two candidates yet" in report
    assert "`one` (β = 1): 1 of 3 claims reproduced" in report
    assert "Not yet comparable: `half`" in report


def test_the_docs_numbers_of_the_rerun_factor_arm_are_the_committed_results():
    # docs/candidates.md: the semigradient on-policy β = 0 runs against the factor study's β = 0 arm (older code)
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    today = pd.read_csv(root / "results" / "semigradient" / "results.csv")
    then = pd.read_csv(root / "results" / "thesis" / "results.csv")
    today = today[(today["sweep"] == "onpolicy") & (today["algo"] == "dbrm")]
    then = then[(then["sweep"] == "factors_residual_weight") & (then["residual_weight"] == 0.0)]
    today = today[today["seed"].isin(then["seed"].unique())]  # the factor arm's seeds 0-9 (on-policy has 0-49)
    doc = (root / "docs" / "candidates.md").read_text()
    for env in ("Acrobot-v1", "MountainCar-v0"):
        a, b = (frame[frame["env"] == env].sort_values(["seed", "timestep"]).reset_index(drop=True) for frame in (today, then))
        assert len(a) == len(b) == 110
        first = a["timestep"] <= 6_000
        assert (a["mc_return"][first] == b["mc_return"][first]).all()
        assert (a["mc_return"][~first] != b["mc_return"][~first]).any()
        means = [frame[frame["timestep"] == 60_000]["mc_return"].mean() for frame in (a, b)]
        assert f"{means[0]:.1f}" in doc and f"{means[1]:.1f}" in doc, (env, means)


def test_a_part_named_after_the_q_learning_arm_is_one_row_under_dqn_and_double_dqn(tmp_path):
    claim = "DBRM reaches a lower L_D(f;f) than Q-learning"
    for name, arm, verdict in (("dqn", "DQN", REPRODUCED), ("double", "Double DQN", NOT_REPRODUCED)):
        (tmp_path / name).mkdir()
        rows = [
            dict(section="On-policy (Fig. 4.1)", claim=claim, part="", family="thesis", verdict=verdict, label=verdict),
            dict(
                section="On-policy (Fig. 4.1)",
                claim=claim,
                part=f"Acrobot-v1: {arm}'s L_D(f; f) above DBRM's",
                family="thesis",
                verdict=verdict,
                label=verdict,
            ),
        ]
        pd.DataFrame(rows).to_csv(tmp_path / name / "claims.csv", index=False)
    table = candidates_frame((Candidate("dqn", "", tmp_path / "dqn"), Candidate("double", "", tmp_path / "double")))
    assert table["part"].tolist() == ["", "Acrobot-v1: Q-learning's L_D(f; f) above DBRM's"]
    assert table[["dqn", "double"]].values.tolist() == [[REPRODUCED, NOT_REPRODUCED]] * 2


@pytest.mark.slow
def test_a_semigradient_reproduction_reuses_the_base_runs_and_trains_dbrm_at_beta_zero(tmp_path, capsys):
    base, candidate = tmp_path / "smoke", tmp_path / "semigradient_smoke"
    assert main(["onpolicy", "--profile", "smoke", "--out", str(base), "--workers", "1", "--no-progress"]) == 0
    args = ["onpolicy", "chain", "--profile", "semigradient_smoke", "--out", str(candidate), "--workers", "1"]
    assert main([*args, "--no-progress", "--reuse-from", str(base)]) == 0
    out = capsys.readouterr().out
    n_dqn = sum(run.algo == "dqn" for run in profile_spec("onpolicy", "smoke").runs)
    assert f"--reuse-from: {n_dqn} finished runs of {base} (profile smoke) copied to {candidate}" in out
    theirs, mine = (pd.read_csv(folder / RESULTS_FILE).set_index(["run_id", "timestep"]) for folder in (base, candidate))
    dqn = mine[mine["algo"] == "dqn"]
    pd.testing.assert_frame_equal(dqn, theirs.loc[dqn.index])  # copied, not trained again
    dbrm = mine[mine["algo"] == "dbrm"]
    assert len(dbrm) == len(theirs[theirs["algo"] == "dbrm"])
    assert not np.allclose(dbrm["loss"].dropna(), theirs.loc[dbrm.index, "loss"].dropna())  # β = 0 trains otherwise
    report = (candidate / "REPORT.md").read_text()
    assert "A semi-gradient candidate of the `smoke` profile" in report
    assert "DBRM's residual weight β = 0" in report  # the chain MDP at β = 0
    sections = pd.read_csv(candidate / "sections.csv", keep_default_na=False)
    assert sections["section"].tolist() == ["On-policy (Fig. 4.1)", "Chain MDP (Fig. 4.4)"]
    assert (sections["progress"] == "").all()
