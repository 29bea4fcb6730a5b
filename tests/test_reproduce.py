"""The reproduction's report logic on synthetic results whose verdicts are known, and its command line."""

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.experiments.profiles import (
    DEEPQ_PROFILES,
    NEEDS,
    PLANNED_SEEDS,
    PROFILES,
    SEMIGRADIENT_PROFILES,
    base_profile,
    profile_spec,
)
from sb3_dbrm.experiments.reproduce import main
from sb3_dbrm.experiments.settings import setting_changes
from sb3_dbrm.experiments.spec import parse_spec
from sb3_dbrm.experiments.spec_checks import SpecError
from sb3_dbrm.reports import pnorm, thesis
from sb3_dbrm.reports.claims import NOT_REPRODUCED, REPRODUCED, UNDERPOWERED, decide

ROOT = Path(__file__).resolve().parents[1]
FINAL = {  # (env, algo) -> final return: DBRM wins CartPole, ties Acrobot, loses MountainCar
    ("CartPole-v1", "dbrm"): 480.0,
    ("CartPole-v1", "dqn"): 250.0,
    ("Acrobot-v1", "dbrm"): -90.0,
    ("Acrobot-v1", "dqn"): -88.0,
    ("MountainCar-v0", "dbrm"): -190.0,
    ("MountainCar-v0", "dqn"): -120.0,
}


# the claims decide from 10 runs per group (claims.MIN_SEEDS, the thesis profile's seeds); fewer are underpowered
SEEDS = 10


def _grid(
    final: dict, residual: dict, extra: dict | None = None, seeds: int = SEEDS, noise_level: float = 0.0
) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for (env, algo), value in final.items():
        for seed in range(seeds):
            run_id = f"{algo}_{env}_{noise_level}_{seed}_{extra}"
            for timestep in range(0, 3001, 1000):
                progress = timestep / 3000
                rows.append(
                    dict(
                        run_id=run_id,
                        algo=algo,
                        env=env,
                        seed=seed,
                        noise_level=noise_level,
                        timestep=timestep,
                        mc_return=progress * value + rng.normal(0, 2),
                        loss=residual[algo] * (2 - progress),
                        bellman_residual=residual[algo] * (2 - progress) * rng.uniform(0.9, 1.1),
                        **(extra or {}),
                    )
                )
    return pd.DataFrame(rows)


RESIDUAL = {"dbrm": 0.01, "dqn": 1.0}


def _verdicts(section: thesis.Section) -> dict[str, str]:
    # a section's claims decided together, as one family would be
    return {claim.claim: claim.verdict for claim in decide(section.claims)}


def test_onpolicy_claims_and_figure(tmp_path):
    section = thesis.onpolicy_section(_grid(FINAL, RESIDUAL), tmp_path)
    verdicts = _verdicts(section)
    assert verdicts["DBRM significantly outperforms Q-learning on CartPole on-policy"] == REPRODUCED
    assert verdicts["DBRM compares favorably to Q-learning on Acrobot-v1 on-policy"] == REPRODUCED
    assert verdicts["DBRM compares favorably to Q-learning on MountainCar-v0 on-policy"] == NOT_REPRODUCED
    assert verdicts["DBRM reaches a lower L_D(f;f) than Q-learning"] == REPRODUCED
    assert (tmp_path / "fig4_1_onpolicy.png").stat().st_size > 20_000
    assert f"| CartPole-v1 | dbrm | {SEEDS} |" in section.markdown


def test_lower_residual_claim_fails_when_dqn_is_lower(tmp_path):
    section = thesis.onpolicy_section(_grid(FINAL, {"dbrm": 1.0, "dqn": 0.01}), tmp_path)
    assert _verdicts(section)["DBRM reaches a lower L_D(f;f) than Q-learning"] == NOT_REPRODUCED


def test_noise_claim(tmp_path):
    frames = []
    for level, (dbrm, dqn) in {0.0: (-120.0, -120.0), 0.4: (-195.0, -130.0)}.items():
        final = {("MountainCar-v0", "dbrm"): dbrm, ("MountainCar-v0", "dqn"): dqn}
        frames.append(_grid(final, RESIDUAL, noise_level=level))
    section = thesis.noise_section(pd.concat(frames), tmp_path)
    assert list(_verdicts(section).values()) == [REPRODUCED]
    assert (tmp_path / "fig4_2_noise.png").exists()


def test_offline_claims(tmp_path):
    offline = {**FINAL, ("Acrobot-v1", "dbrm"): -499.0, ("CartPole-v1", "dbrm"): 150.0, ("MountainCar-v0", "dqn"): -121.0}
    section = thesis.offline_section(_grid(offline, RESIDUAL), _grid(FINAL, RESIDUAL), tmp_path)
    verdicts = _verdicts(section)
    assert verdicts["DBRM breaks down off-policy on Acrobot"] == REPRODUCED
    assert verdicts["DBRM degrades off-policy on CartPole-v1 (on-policy above off-policy)"] == REPRODUCED
    # the same return on and off (-190, SD 2 over 10 seeds): the refutation test shows any advantage below the margin
    assert verdicts["DBRM degrades off-policy on MountainCar-v0 (on-policy above off-policy)"] == NOT_REPRODUCED
    # off-policy DQN within the margin of on-policy DQN on every env: equivalence shown
    assert verdicts["Q-learning is not sensitive to off-policy data"] == REPRODUCED


def test_pnorm_claim(tmp_path):
    frames = [
        _grid({("Acrobot-v1", "pnorm_dbrm"): value}, {"pnorm_dbrm": 0.1}, extra={"p": p})
        for p, value in {2: -500.0, 6: -300.0, 10: -150.0}.items()
    ]
    section = pnorm.pnorm_section(pd.concat(frames), tmp_path)
    assert list(_verdicts(section).values()) == [REPRODUCED]


def test_drift_claims(tmp_path):
    rng = np.random.default_rng(1)
    scale = {"a": 0.01, "b": 0.5, "c": 2.0, "d": 0.02}
    rows = [
        dict(seed=seed, restart=restart, t=t, kind=kind, delta=rng.normal(0, scale[kind]))
        for seed in range(SEEDS)
        for restart in range(4)
        for t in range(20)
        for kind in scale
    ]
    section = thesis.drift_section(pd.DataFrame(rows), tmp_path)
    assert set(_verdicts(section).values()) == {REPRODUCED}
    assert (tmp_path / "figB_2_drift.png").exists()


def test_report_lists_every_claim(tmp_path):
    sections = [thesis.onpolicy_section(_grid(FINAL, RESIDUAL), tmp_path)]
    claims = thesis.write_report(sections, tmp_path / "REPORT.md", "# header\n")
    text = (tmp_path / "REPORT.md").read_text()
    assert len(claims) == 4 and all(claim.claim in text for claim in claims)
    assert "![On-policy (Fig. 4.1)](fig4_1_onpolicy.png)" in text


FACTOR_SWEEPS = NEEDS["factors"][1:]  # factors, timeouts, time_limit, exploration, deepq_head


@pytest.mark.parametrize("experiment", ["onpolicy", "noise", "noise_envs", "offline", "pnorm", *FACTOR_SWEEPS])
@pytest.mark.parametrize("profile", list(PROFILES))
def test_every_profile_builds_valid_specs(experiment, profile):
    if profile in SEMIGRADIENT_PROFILES and experiment == "factors":  # the β sweep is not a semi-gradient candidate's
        with pytest.raises(SpecError, match="varies the residual weight"):
            profile_spec(experiment, profile)
        return
    spec = profile_spec(experiment, profile)
    # a deepq or semi-gradient profile has the sizes of the thesis's, quick or smoke
    sizes = DEEPQ_PROFILES.get(base_profile(profile), base_profile(profile))
    seeds = {"thesis": set(PLANNED_SEEDS.get(experiment, range(10))), "quick": {0, 1, 2}, "smoke": {0, 1}}[sizes]
    if experiment in FACTOR_SWEEPS and sizes == "quick":
        seeds = {0, 1}
    assert {run.seed for run in spec.runs} == seeds
    # one run per point of the grid, each seed with the same runs
    per_seed = {seed: sorted(run.run_id.replace(f"seed{seed}", "") for run in spec.runs if run.seed == seed) for seed in seeds}
    assert len(spec.runs) == len(seeds) * len(per_seed[0]) and len({tuple(runs) for runs in per_seed.values()}) == 1


def test_factor_sweeps_change_one_thing_from_the_thesis_settings():
    onpolicy = profile_spec("onpolicy", "thesis")
    head = {"dueling": True, "head_net_arch": [256], "head_activation_fn": "relu", "head_init": "glorot"}
    schedule = {"exploration_fraction": [("1", "0.1")], "exploration_initial_eps": [("0.1", "1")]}
    expected = {
        "factors": {"dbrm": {"residual_weight": [("1", "0"), ("1", "0.25"), ("1", "0.5"), ("1", "0.75")]}},
        "timeouts": {"dbrm": {"replay_buffer_kwargs.handle_timeout_termination": [(None, "false")]}},
        "time_limit": {algo: {"max_episode_steps": [("500", "1000"), ("200", "1000")]} for algo in ("dqn", "dbrm")},
        "exploration": {algo: schedule for algo in ("dqn", "dbrm")},
        "deepq_head": {
            "double_dqn": {
                "algorithm": [("DQN", "DoubleDQN")],
                **{f"policy_kwargs.{key}": [(None, json.dumps(value).strip('"'))] for key, value in head.items()},
            },
            # against DBRMPolicy's defaults: 64-64 tanh is DBRM's already, and a ReLU its head's default activation
            "dbrm": {
                "policy_kwargs.dueling": [("false", "true")],
                "policy_kwargs.head_net_arch": [("[]", "[256]")],
                "policy_kwargs.head_init": [("torch", "glorot")],
            },
        },
    }
    for experiment in FACTOR_SWEEPS:
        spec = profile_spec(experiment, "thesis")
        assert {(run.env_id, run.seed) for run in spec.runs} == {
            (env, seed) for env in ("Acrobot-v1", "MountainCar-v0") for seed in range(10)
        }
        for run in spec.runs:
            assert (run.n_timesteps, run.n_evals, run.eval_episodes, run.eval_max_episode_steps) == (60_000, 11, 100, 1_000)
        assert setting_changes(onpolicy, spec) == expected[experiment], experiment
    # H3's Double DQN: the on-policy DQN's settings and the head; the β = 0 and 0.5 runs keep their ids
    (dqn,) = {json.dumps(run.hyperparams) for run in onpolicy.runs if run.algo == "dqn"}
    (double,) = {json.dumps(run.hyperparams) for run in profile_spec("deepq_head", "thesis").runs if run.algo == "double_dqn"}
    assert json.loads(double) == dict(json.loads(dqn), policy_kwargs={**json.loads(dqn)["policy_kwargs"], **head})
    ids = {run.run_id for run in profile_spec("factors", "thesis").runs}
    assert {
        "dbrm_Acrobot-v1_noise0.0_seed0_residual_weight0.0",
        "dbrm_MountainCar-v0_noise0.0_seed9_residual_weight0.5",
    } <= ids


def test_setting_changes_say_what_the_spec_that_ran_says():
    onpolicy = profile_spec("onpolicy", "thesis")
    raw = profile_spec("time_limit", "thesis").raw
    changed = setting_changes(onpolicy, parse_spec(dict(raw, max_episode_steps=2_000)))
    assert changed["dbrm"] == {"max_episode_steps": [("500", "2000"), ("200", "2000")]}


def test_quick_profile_keeps_the_thesis_settings():
    shipped, quick = profile_spec("onpolicy", "thesis"), profile_spec("onpolicy", "quick")
    assert shipped.raw["hyperparams"] == quick.raw["hyperparams"]


def test_chain_experiment_from_the_command_line(tmp_path, capsys):
    assert main(["chain", "--out", str(tmp_path)]) == 0
    assert "reproduced: DBRM drifts on the chain MDP" in capsys.readouterr().out
    assert (tmp_path / "fig4_4_chain.png").exists() and "Chain MDP" in (tmp_path / "REPORT.md").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["nonsense"], "argument EXPERIMENT: invalid choice: 'nonsense'"),
        (["all", "--profile", "huge"], "argument --profile: invalid choice: 'huge'"),
        (["all", "--workers", "0"], "argument --workers: expected an integer >= 1, got 0"),
        (["all", "--out", "FILE"], "argument --out: FILE is a file, not a folder"),
        (["all", "--out", "FILE/sub"], "argument --out: FILE/sub is under "),
        (["all", "--address", "auto"], "--address is for --executor ray"),
        (["all", "--engine", "gpu"], "argument --engine: invalid choice: 'gpu'"),
    ],
)
def test_bad_arguments_are_usage_errors_and_write_nothing(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("mine")
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["FILE"] and (tmp_path / "FILE").read_text() == "mine"


@pytest.mark.slow
def test_smoke_profile_end_to_end(tmp_path):
    # The real pipeline on a tiny grid: sweeps, saved models, the drift analysis, figures, REPORT.md
    assert main(["drift", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "residual drift" in report and (tmp_path / "figB_2_drift.png").exists()
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", "offline"} and set(results["seed"]) == {0, 1}
    # the default engine: every run trained in a fleet
    markers = [
        json.loads(path.read_text())
        for sweep in ("onpolicy", "offline")
        for path in (tmp_path / "runs" / sweep).glob("*/done.json")
    ]
    assert markers and all(marker.get("engine") == "fleet" for marker in markers)
    # A rerun finds every run finished and only rebuilds the report
    assert main(["drift", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0


@pytest.mark.slow
def test_smoke_profile_on_the_sb3_engine(tmp_path, monkeypatch):
    # the default engine is the fleet (test_smoke_profile_end_to_end); --engine sb3 trains one model per run and
    # collects one dataset per model: the off-policy experiment, with the on-policy runs it is compared with, on
    # CartPole (the drift analysis and the other envs are the fleet test's)
    smoke = PROFILES["smoke"]
    one_env = {name: {**smoke[name], "grid.env": ["CartPole-v1"]} for name in ("onpolicy", "offline")}
    monkeypatch.setitem(PROFILES, "smoke_cartpole", one_env)
    assert main(["offline", "--profile", "smoke_cartpole", "--out", str(tmp_path), "--workers", "1", "--engine", "sb3"]) == 0
    assert "--engine sb3" in (tmp_path / "REPORT.md").read_text()
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", "offline"} and set(results["seed"]) == {0, 1}
    folders = [tmp_path / "runs" / name for name in ("onpolicy", "offline", "datasets")]
    markers = [json.loads(path.read_text()) for folder in folders for path in folder.glob("*/done.json")]
    n_datasets = len(list((tmp_path / "runs" / "datasets").glob("*/done.json")))
    assert n_datasets == 2 and len(markers) == len(results[["sweep", "run_id"]].drop_duplicates()) + n_datasets
    assert not any("engine" in marker for marker in markers)


def _report_section(report: str, title: str) -> str:
    """The Markdown of one section of REPORT.md."""
    return report.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def _claim_row(report: str, claim: str) -> str:
    table = report.split("## Claims\n", 1)[1].split("### Evidence", 1)[0]  # the claims' table, not the sensitivity's
    (row,) = [line for line in table.splitlines() if line.startswith(f"| {claim}")]
    # the smoke profile's 2 seeds are too few to decide: underpowered (claims.MIN_SEEDS)
    assert re.search(r"\| \*\*(reproduced|not reproduced|inconclusive|underpowered at n = 2)\*\* \|", row), row
    return row


@pytest.mark.slow
def test_noise_section_end_to_end(tmp_path, capsys):
    # MountainCar at noise 0 and 0.4, DQN and DBRM, 2 seeds, 300 steps: the sweep, the figure, the table, the claim
    assert main(["noise", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    assert "DBRM degrades with noise faster than Q-learning (MountainCar, noise 0 to 0.4)" in capsys.readouterr().out
    report = (tmp_path / "REPORT.md").read_text()
    _claim_row(report, "DBRM degrades with noise faster than Q-learning (MountainCar, noise 0 to 0.4)")
    section = _report_section(report, "Noise sweep (Fig. 4.2)")
    assert "![Noise sweep (Fig. 4.2)](fig4_2_noise.png)" in section
    rows = [line.split(" | ")[:3] for line in section.splitlines() if line.startswith(("| dbrm |", "| dqn |"))]
    assert rows == [["| dbrm", "0", "2"], ["| dbrm", "0.4", "2"], ["| dqn", "0", "2"], ["| dqn", "0.4", "2"]]
    assert (tmp_path / "fig4_2_noise.png").read_bytes()[:4] == b"\x89PNG"
    results = pd.read_csv(tmp_path / "results.csv")
    mountaincar = results[results["sweep"] == "mountaincar_noise"]
    assert set(mountaincar["env"]) == {"MountainCar-v0"} and set(mountaincar["noise_level"]) == {0.0, 0.4}
    assert set(mountaincar["seed"]) == {0, 1} and results.groupby("run_id").size().eq(3).all()  # 3 evaluations per run


@pytest.mark.slow
def test_pnorm_section_end_to_end(tmp_path, capsys):
    # p = 2, 6, 10 on an Acrobot exploration buffer per seed (a DQN trained for 300 steps, then acting 60% at random)
    assert main(["pnorm", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    assert "p = 10 learns Acrobot off-policy where p = 2 fails" in capsys.readouterr().out
    report = (tmp_path / "REPORT.md").read_text()
    _claim_row(report, "p = 10 learns Acrobot off-policy where p = 2 fails")
    section = _report_section(report, "Higher norms (Fig. 4.5, B.1)")
    assert [line.split(" | ")[:3] for line in section.splitlines() if line.startswith("| Acrobot")] == [
        ["| Acrobot-v1", "2", "2"],
        ["| Acrobot-v1", "6", "2"],
        ["| Acrobot-v1", "10", "2"],
    ]
    assert (tmp_path / "fig4_5_pnorm.png").read_bytes()[:4] == b"\x89PNG"
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["algo"]) == {"pnorm_dbrm"} and sorted(set(results["p"])) == [2, 6, 10]
    # one dataset per seed, shared by the three p
    assert len(list((tmp_path / "runs" / "datasets").glob("*/dataset.npz"))) == 2


def _env_table(markdown: str, env: str) -> list[str]:
    """The rows of the factor study's table of one env."""
    table = markdown.split(f"**{env}**\n", 1)[1].lstrip("\n").split("\n\n", 1)[0]
    return table.splitlines()[2:]


@pytest.mark.slow
def test_factors_section_end_to_end(tmp_path, capsys):
    # the thesis settings of DQN and DBRM, H1 to H3 for both arms, β and timeouts terminal on MountainCar, 2 seeds,
    # 300 steps each
    assert main(["factors", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    report = (tmp_path / "REPORT.md").read_text()
    claims = [
        f"(factor study, not a thesis claim) {claim} on MountainCar-v0"
        for claim in (
            "H1 (time limit) brings DBRM level with DQN under the same factor",
            "H2 (ε schedule) improves DQN over the thesis settings",
            "H3 (deepq head) improves Double DQN over DQN at the thesis settings",
            "β = 0 (semi-gradient) improves DBRM over the thesis settings",
            "β = 0.25 brings DBRM level with DQN at the thesis settings",
            "timeouts terminal improves DBRM over the thesis settings",
        )
    ]
    for claim in claims:
        assert f"underpowered: {claim}" in out  # 2 seeds
        _claim_row(report, claim)
    section = _report_section(report, "Factor study: why DBRM fails on Acrobot and MountainCar")
    rows = _env_table(section, "MountainCar-v0")
    # thesis settings, H1, H2 (DQN, DBRM), H3 (Double DQN, DBRM), β = 0, 0.25, 0.5, 0.75, timeouts terminal (DBRM)
    assert len(rows) == 13
    # each row: the per-seed count of terminated training episodes and the final diagnostics, all measured
    assert all(re.search(r"\| \d+, \d+ \| -?[\d.]+ \| -?[\d.]+ \| [\d.]+ \|$", row) for row in rows), rows
    assert "`max_episode_steps` 200 → 1000" in section  # what H1 changed, from the smoke spec
    for figure in ("factors.png", "factors_hypotheses.png"):
        assert (tmp_path / figure).read_bytes()[:4] == b"\x89PNG"
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", *(profile_spec(name, "smoke").name for name in FACTOR_SWEEPS)}
    assert set(results["algo"]) == {"dqn", "double_dqn", "dbrm"}


def _factor_runs(values: dict[str, float], sweep: str, extra: dict | None = None, algo: str = "dbrm") -> pd.DataFrame:
    # one variant on MountainCar, 10 seeds: final return (plus the seed), then the diagnostics in the last row
    frame = _grid({("MountainCar-v0", "dbrm"): 0.0}, RESIDUAL, extra).assign(sweep=sweep)
    frame = frame.assign(algo=algo, run_id=frame["run_id"].str.replace("dbrm", algo))
    frame["mc_return"] = frame["seed"].map(lambda seed: values["return"] + seed)
    frame["terminations"] = frame["timestep"] // 1000 * values["successes"]
    for column in ("q0", "mc0", "action_gap"):
        frame[column] = np.where(frame["timestep"] == 3000, values[column], np.nan)
    return frame


FLAT = dict(successes=1, q0=-95.0, mc0=-86.0, action_gap=0.05)


def _factor_study(final: dict[tuple[str, str], float]) -> tuple[pd.DataFrame, list[pd.DataFrame]]:
    """The on-policy frame and the factor sweeps' frames: (sweep, algo) -> final return, β = 0 learning."""
    frames = {}
    for (sweep, algo), value in final.items():
        extra = {"residual_weight": 0.0} if sweep == "factors_residual_weight" else None
        values = dict(FLAT, **{"return": value})
        if extra:  # the semi-gradient learns: successes, calibrated values, a clear action gap
            values.update(successes=50, q0=-60.0, mc0=-62.0, action_gap=0.6)
        frames.setdefault(sweep, []).append(_factor_runs(values, sweep, extra, algo))
    if ("factors_residual_weight", "dbrm") in final:  # β = 0.5: no better than the thesis settings
        half = _factor_runs(dict(FLAT, **{"return": -200.0}), "factors_residual_weight", {"residual_weight": 0.5})
        frames["factors_residual_weight"].append(half)
    frames = {sweep: pd.concat(parts, ignore_index=True) for sweep, parts in frames.items()}
    cartpole = _grid({("CartPole-v1", "dbrm"): 100.0}, RESIDUAL).assign(sweep="onpolicy")  # not in the factor sweeps
    onpolicy = pd.concat([frames.pop("onpolicy"), cartpole], ignore_index=True)
    return onpolicy, list(frames.values())


STUDY = {
    ("onpolicy", "dbrm"): -200.0,
    ("onpolicy", "dqn"): -150.0,
    ("factors_residual_weight", "dbrm"): -120.0,  # β = 0; β = 0.5 at -200
    ("factors_timeouts", "dbrm"): -210.0,
    ("factors_time_limit", "dqn"): -150.0,
    ("factors_time_limit", "dbrm"): -150.0,
    ("factors_deepq_head", "double_dqn"): -100.0,
    ("factors_deepq_head", "dbrm"): -190.0,
}


def test_factor_study_judges_each_factor_against_the_thesis_settings_and_the_q_learning_arm(tmp_path):
    from sb3_dbrm.reports.factors import factors_section

    onpolicy, factors = _factor_study(STUDY)
    section = factors_section(onpolicy, factors, tmp_path)
    decided = decide(section.claims)
    verdicts = {claim.claim.split(") ", 1)[1].removesuffix(" on MountainCar-v0"): claim.verdict for claim in decided}
    assert verdicts == {
        # H1: DBRM level with DQN under the same time limit (the MountainCar margin is 4.96), better than at the
        # thesis settings; DQN the same with H1 as without: an improvement of the margin is refuted
        "H1 (time limit) brings DBRM level with DQN under the same factor": REPRODUCED,
        "H1 (time limit) improves DBRM over the thesis settings": REPRODUCED,
        "H1 (time limit) improves DQN over the thesis settings": NOT_REPRODUCED,
        # H3: both arms improve, Double DQN more
        "H3 (deepq head) brings DBRM level with Double DQN under the same factor": NOT_REPRODUCED,
        "H3 (deepq head) improves DBRM over the thesis settings": REPRODUCED,
        "H3 (deepq head) improves Double DQN over DQN at the thesis settings": REPRODUCED,
        # DBRM's own factors, against DQN at the thesis settings
        "β = 0 (semi-gradient) brings DBRM level with DQN at the thesis settings": REPRODUCED,
        "β = 0 (semi-gradient) improves DBRM over the thesis settings": REPRODUCED,
        "β = 0.5 brings DBRM level with DQN at the thesis settings": NOT_REPRODUCED,
        "β = 0.5 improves DBRM over the thesis settings": NOT_REPRODUCED,  # the same as the thesis settings
        "timeouts terminal brings DBRM level with DQN at the thesis settings": NOT_REPRODUCED,
        "timeouts terminal improves DBRM over the thesis settings": NOT_REPRODUCED,
    }
    assert all(claim.claim.startswith("(factor study, not a thesis claim)") and claim.family == "factors" for claim in decided)
    level = next(claim for claim in decided if "level with" in claim.claim)
    assert level.test == "non-inferiority (Welch t)" and level.margin == pytest.approx(0.05 * (200 - 100.849))
    # CartPole is not in the factor sweeps; one table per env, a row per factor and algorithm, in the study's order
    stated = "margin of 5% of the env's span from random play to the best known return (MountainCar-v0 4.96)"
    assert "CartPole" not in section.markdown and stated in section.markdown
    rows = _env_table(section.markdown, "MountainCar-v0")
    assert [tuple(cell.strip() for cell in row.split("|")[1:3]) for row in rows] == [
        ("thesis settings", "DBRM"),
        ("thesis settings", "DQN"),
        ("H1 (time limit)", "DBRM"),
        ("H1 (time limit)", "DQN"),
        ("H3 (deepq head)", "DBRM"),
        ("H3 (deepq head)", "Double DQN"),
        ("β = 0 (semi-gradient)", "DBRM"),
        ("β = 0.5", "DBRM"),
        ("timeouts terminal", "DBRM"),
    ]
    # each row: n, mean [CI], IQM, per-seed successes and the final diagnostics
    row = next(line for line in rows if "semi-gradient" in line)
    assert f"| {SEEDS} | -115.5 [" in row and "] | -115.5 | " + ", ".join(["150"] * SEEDS) + " | -60 | -62 | 0.6 |" in row
    for figure in ("factors.png", "factors_hypotheses.png"):
        assert (tmp_path / figure).stat().st_size > 20_000
    assert "![Hypotheses H1 to H3](factors_hypotheses.png)" in section.markdown


def test_factor_study_says_what_each_factor_changed_from_the_specs(tmp_path):
    from sb3_dbrm.reports.factors import factors_section

    onpolicy_spec = profile_spec("onpolicy", "thesis")
    changes = {
        profile_spec(name, "thesis").name: setting_changes(onpolicy_spec, profile_spec(name, "thesis"))
        for name in FACTOR_SWEEPS
    }
    onpolicy, factors = _factor_study(STUDY)
    text = factors_section(onpolicy, factors, tmp_path, changes=changes).markdown
    for line in (
        "- **H1 (time limit)** (`factors_time_limit`): DQN and DBRM: `max_episode_steps` 500 or 200 → 1000.",
        "- **H2 (ε schedule)** (`factors_exploration`): DQN and DBRM: `exploration_fraction` 1 → 0.1; "
        "`exploration_initial_eps` 0.1 → 1.",
        "- **β** (`factors_residual_weight`): DBRM: `residual_weight` 1 → 0 or 0.25 or 0.5 or 0.75.",
    ):
        assert line in text
    assert "Double DQN: `algorithm` DQN → DoubleDQN; `policy_kwargs.dueling` true; `policy_kwargs.head_net_arch` [256]" in text


def test_factor_claims_are_underpowered_below_ten_seeds():
    from sb3_dbrm.reports.factors import factor_claims, factor_frame

    onpolicy, factors = _factor_study(STUDY)
    few = [frame[frame["seed"] < 3] for frame in (onpolicy, *factors)]
    verdicts = decide(factor_claims(factor_frame(few[0], few[1:])))
    assert len(verdicts) == 12 and {verdict.verdict for verdict in verdicts} == {UNDERPOWERED}


def test_the_pnorm_section_tells_seeds_failing_at_every_p_from_those_failing_at_some(tmp_path):
    # seeds 0 and 1 fail at every p, seed 2 at p = 2 only; the others learn at every p
    finals = {(seed, p): -120.0 for seed in range(SEEDS) for p in (2, 6, 10)}
    finals.update({(0, p): -500.0 for p in (2, 6, 10)} | {(1, p): -480.0 for p in (2, 6, 10)} | {(2, 2): -450.0})
    rows = [
        dict(
            run_id=f"{seed}_{p}",
            algo="pnorm_dbrm",
            env="Acrobot-v1",
            seed=seed,
            p=p,
            timestep=t,
            mc_return=value * t,
            loss=0.1,
            bellman_residual=0.1,
            q0=-50.0 - p,
            mc0=-60.0,
        )
        for (seed, p), value in finals.items()
        for t in (0, 1)
    ]
    section = pnorm.pnorm_section(pd.DataFrame(rows), tmp_path)
    table = section.markdown.split("**Acrobot-v1**, final MC return per seed", 1)[1]
    assert "| seed | p = 2 | p = 6 | p = 10 |" in table
    assert "| 2 | -450.0 (-52.0 / -60.0) | -120.0 (-56.0 / -60.0) | -120.0 (-60.0 / -60.0) |" in table
    assert f"Below -400 at every p: seeds 0, 1; at some p only: seeds 2 (p = 2) ({SEEDS} seeds)." in table


def test_the_q_learning_arm_is_double_dqn_where_the_runs_have_it(tmp_path):
    # the deepq profile's Q-learning arm: the same numbers give the same verdicts, the evidence names Double DQN
    double = {(env, "double_dqn" if algo == "dqn" else algo): value for (env, algo), value in FINAL.items()}
    residual = {"double_dqn": RESIDUAL["dqn"], "dbrm": RESIDUAL["dbrm"]}
    dqn, double_dqn = (thesis.onpolicy_section(_grid(*args), tmp_path) for args in ((FINAL, RESIDUAL), (double, residual)))
    assert _verdicts(double_dqn) == _verdicts(dqn)
    assert all("Double DQN" in claim.evidence for claim in decide(double_dqn.claims))
    assert not any("Double DQN" in claim.evidence for claim in decide(dqn.claims))


def test_factor_study_under_deepq_judges_each_factor_against_the_deepq_settings(tmp_path):
    from sb3_dbrm.experiments.deepq_profile import BASE_LABEL, FACTOR_LABELS
    from sb3_dbrm.reports.factors import factors_section

    # the thesis study's numbers, with deepq's Q-learning arm (Double DQN) everywhere
    study = {(sweep, "double_dqn" if algo == "dqn" else algo): value for (sweep, algo), value in STUDY.items()}
    onpolicy, factors = _factor_study(study)
    section = factors_section(onpolicy, factors, tmp_path, base=BASE_LABEL, labels=FACTOR_LABELS)
    # the same numbers as the thesis settings' study above, so the same verdicts, named after deepq's settings
    verdicts = {
        claim.claim.split(") ", 1)[1].removesuffix(" on MountainCar-v0"): claim.verdict for claim in decide(section.claims)
    }
    assert verdicts == {
        "H1 (time limit) brings DBRM level with Double DQN under the same factor": REPRODUCED,
        "H1 (time limit) improves DBRM over the deepq settings": REPRODUCED,
        "H1 (time limit) improves Double DQN over the deepq settings": NOT_REPRODUCED,
        "H3 (no deepq head) brings DBRM level with Double DQN under the same factor": NOT_REPRODUCED,
        "H3 (no deepq head) improves DBRM over the deepq settings": REPRODUCED,
        "H3 (no deepq head) improves Double DQN over the deepq settings": REPRODUCED,
        "β = 0 (semi-gradient) brings DBRM level with Double DQN at the deepq settings": REPRODUCED,
        "β = 0 (semi-gradient) improves DBRM over the deepq settings": REPRODUCED,
        "β = 0.5 brings DBRM level with Double DQN at the deepq settings": NOT_REPRODUCED,
        "β = 0.5 improves DBRM over the deepq settings": NOT_REPRODUCED,
        "timeouts bootstrapped brings DBRM level with Double DQN at the deepq settings": NOT_REPRODUCED,
        "timeouts bootstrapped improves DBRM over the deepq settings": NOT_REPRODUCED,
    }
    rows = _env_table(section.markdown, "MountainCar-v0")
    assert [tuple(cell.strip() for cell in row.split("|")[1:3]) for row in rows][:2] == [
        ("deepq settings", "DBRM"),
        ("deepq settings", "Double DQN"),
    ]
    assert "The deepq settings are the on-policy experiment's runs" in section.markdown


def test_a_section_beside_the_onpolicy_experiment_reads_its_own_seeds_only(tmp_path):
    # the committed thesis record without the on-policy seeds run to the plan (10-49): the on-policy section waits
    # for them, the off-policy, drift and factor sections do not, and compare runs of their own seeds 0-9 only
    from sb3_dbrm.experiments.reproduction import Reproduction

    results = pd.read_csv(ROOT / "results" / "thesis" / "results.csv")
    full = results[results["sweep"] == "onpolicy"]
    results[(results["sweep"] != "onpolicy") | (results["seed"] < 10)].to_csv(tmp_path / "results.csv", index=False)
    job = Reproduction(tmp_path, "thesis", 1, train=False)
    assert job.own_seeds("onpolicy") == set(range(50)) and job.own_seeds("offline") == set(range(10))
    assert job.incomplete("onpolicy") is not None
    assert all(job.incomplete(experiment) is None for experiment in ("offline", "drift", "factors"))
    assert set(job.onpolicy_of("offline")["seed"]) == set(range(10))
    # with every on-policy seed recorded, the off-policy section still compares the same 10 + 10 runs
    results.to_csv(tmp_path / "results.csv", index=False)
    job = Reproduction(tmp_path, "thesis", 1, train=False)
    assert set(job.sweep("onpolicy")["seed"]) == set(full["seed"]) == set(range(50))
    verdicts = decide(job.section("offline").claims)
    sizes = {part.n for verdict in verdicts for part in (verdict.parts or (verdict,)) if part.n}
    assert sizes and sizes <= {(10, 10), (10,)}, sizes
