"""The reproduction's report logic on synthetic results whose verdicts are known, and its command line."""

import json
import re

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.experiments.reproduce import PROFILES, main, profile_spec
from sb3_dbrm.reports import thesis
from sb3_dbrm.reports.claims import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED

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
    return {claim.claim: claim.verdict for claim in section.claims}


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
    assert verdicts["DBRM degrades off-policy on MountainCar-v0 (on-policy above off-policy)"] == INCONCLUSIVE
    assert verdicts["Q-learning is not sensitive to off-policy data"] == REPRODUCED


def test_pnorm_claim(tmp_path):
    frames = [
        _grid({("Acrobot-v1", "pnorm_dbrm"): value}, {"pnorm_dbrm": 0.1}, extra={"p": p})
        for p, value in {2: -500.0, 6: -300.0, 10: -150.0}.items()
    ]
    section = thesis.pnorm_section(pd.concat(frames), tmp_path)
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


@pytest.mark.parametrize("experiment", ["onpolicy", "noise", "noise_envs", "offline", "pnorm", "factors", "timeouts"])
@pytest.mark.parametrize("profile", list(PROFILES))
def test_every_profile_builds_valid_specs(experiment, profile):
    spec = profile_spec(experiment, profile)
    seeds = {"thesis": set(range(10)), "quick": {0, 1, 2}, "smoke": {0, 1}}[profile]
    if experiment in ("factors", "timeouts") and profile == "quick":
        seeds = {0, 1}
    assert {run.seed for run in spec.runs} == seeds
    # one run per point of the grid, each seed with the same runs
    per_seed = {seed: sorted(run.run_id.replace(f"seed{seed}", "") for run in spec.runs if run.seed == seed) for seed in seeds}
    assert len(spec.runs) == len(seeds) * len(per_seed[0]) and len({tuple(runs) for runs in per_seed.values()}) == 1


def test_factor_sweeps_change_one_thing_from_the_onpolicy_dbrm():
    onpolicy = {(run.env_id, run.seed): run for run in profile_spec("onpolicy", "thesis").runs if run.algo == "dbrm"}
    changed = {"factors": {"residual_weight"}, "timeouts": {"replay_buffer_kwargs"}}
    for experiment, keys in changed.items():
        for run in profile_spec(experiment, "thesis").runs:
            base = onpolicy[(run.env_id, run.seed)]
            assert (run.n_timesteps, run.n_evals, run.eval_episodes) == (base.n_timesteps, base.n_evals, base.eval_episodes)
            assert set(run.hyperparams) ^ set(base.hyperparams) == keys
    assert {run.hyperparams["residual_weight"] for run in profile_spec("factors", "thesis").runs} == {0.0, 0.5}
    timeouts = profile_spec("timeouts", "thesis").runs[0].hyperparams["replay_buffer_kwargs"]
    assert timeouts == {"handle_timeout_termination": False}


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
def test_smoke_profile_on_the_sb3_engine(tmp_path):
    # the default engine is the fleet (test_smoke_profile_end_to_end); --engine sb3 trains one model per run
    assert main(["drift", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1", "--engine", "sb3"]) == 0
    assert "--engine sb3" in (tmp_path / "REPORT.md").read_text()
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", "offline"} and set(results["seed"]) == {0, 1}
    folders = [tmp_path / "runs" / sweep for sweep in ("onpolicy", "offline")]
    markers = [json.loads(path.read_text()) for folder in folders for path in folder.glob("*/done.json")]
    assert len(markers) == len(results[["sweep", "run_id"]].drop_duplicates())
    assert not any("engine" in marker for marker in markers)


def _report_section(report: str, title: str) -> str:
    """The Markdown of one section of REPORT.md."""
    return report.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def _claim_row(report: str, claim: str) -> str:
    (row,) = [line for line in report.splitlines() if line.startswith(f"| {claim}")]
    # the smoke profile's 2 seeds are too few to decide: underpowered (claims.MIN_SEEDS)
    assert re.search(r"\| \*\*(reproduced|not reproduced|inconclusive|underpowered)\*\* \|", row), row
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
    assert rows == [["| dbrm", "0.0", "2"], ["| dbrm", "0.4", "2"], ["| dqn", "0.0", "2"], ["| dqn", "0.4", "2"]]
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


@pytest.mark.slow
def test_factors_section_end_to_end(tmp_path, capsys):
    # the on-policy DBRM and DQN against β = 0, β = 0.5 and timeouts terminal on MountainCar, 2 seeds, 300 steps
    assert main(["factors", "--profile", "smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    report = (tmp_path / "REPORT.md").read_text()
    claims = [
        "(factor study, not a thesis claim) DBRM (β = 0, semi-gradient) ends above DBRM (β = 1) on MountainCar-v0",
        "(factor study, not a thesis claim) DBRM (β = 0.5) ends above DBRM (β = 1) on MountainCar-v0",
        "(factor study, not a thesis claim) DBRM, timeouts terminal ends above DBRM (β = 1) on MountainCar-v0",
    ]
    for claim in claims:
        assert claim in out
        _claim_row(report, claim)
    section = _report_section(report, "Factor study: why DBRM fails on Acrobot and MountainCar")
    rows = [line for line in section.splitlines() if line.startswith("| MountainCar-v0 |")]
    assert len(rows) == 5  # DQN, β = 1, β = 0, β = 0.5, timeouts terminal
    # each row: the per-seed count of terminated training episodes and the final diagnostics, all measured
    assert all(re.search(r"\| \d+, \d+ \| -?[\d.]+ \| -?[\d.]+ \| [\d.]+ \|$", row) for row in rows), rows
    assert (tmp_path / "factors.png").read_bytes()[:4] == b"\x89PNG"
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", "factors_residual_weight", "factors_timeouts"}


def _factor_runs(values: dict[str, float], sweep: str, extra: dict | None = None) -> pd.DataFrame:
    # one DBRM variant on MountainCar, 10 seeds: final return (plus the seed), then the diagnostics in the last row
    frame = _grid({("MountainCar-v0", "dbrm"): 0.0}, RESIDUAL, extra).assign(sweep=sweep)
    frame["mc_return"] = frame["seed"].map(lambda seed: values["return"] + seed)
    frame["terminations"] = frame["timestep"] // 1000 * values["successes"]
    for column in ("q0", "mc0", "action_gap"):
        frame[column] = np.where(frame["timestep"] == 3000, values[column], np.nan)
    return frame


def test_factor_study_labels_variants_judges_them_against_dbrm_and_renders(tmp_path):
    from sb3_dbrm.reports.factors import factors_section

    flat = dict(successes=1, q0=-95.0, mc0=-86.0, action_gap=0.05)
    onpolicy = pd.concat(
        [
            _factor_runs(dict(flat, **{"return": -200.0}), "onpolicy"),
            _factor_runs(dict(flat, **{"return": -150.0}), "onpolicy").assign(algo="dqn", run_id=lambda f: f["run_id"] + "q"),
            _grid({("CartPole-v1", "dbrm"): 100.0}, RESIDUAL).assign(sweep="onpolicy"),  # not in the factor sweeps
        ],
        ignore_index=True,
    )
    semi = _factor_runs(
        dict(successes=50, q0=-60.0, mc0=-62.0, action_gap=0.6, **{"return": -120.0}),
        "factors_residual_weight",
        {"residual_weight": 0.0},
    )
    half = _factor_runs(dict(flat, **{"return": -200.0}), "factors_residual_weight", {"residual_weight": 0.5})
    timeouts = _factor_runs(dict(flat, **{"return": -210.0}), "factors_timeouts").assign(run_id=lambda f: f["run_id"] + "t")
    section = factors_section(onpolicy, [pd.concat([semi, half], ignore_index=True), timeouts], tmp_path)
    verdicts = {claim.claim.split(") ", 1)[1]: claim.verdict for claim in section.claims}
    assert verdicts == {
        "DBRM (β = 0, semi-gradient) ends above DBRM (β = 1) on MountainCar-v0": REPRODUCED,
        "DBRM (β = 0.5) ends above DBRM (β = 1) on MountainCar-v0": INCONCLUSIVE,
        "DBRM, timeouts terminal ends above DBRM (β = 1) on MountainCar-v0": NOT_REPRODUCED,
    }
    assert all(claim.claim.startswith("(factor study, not a thesis claim)") for claim in section.claims)
    # CartPole is not in the factor sweeps; each variant's row: per-seed successes and the final diagnostics
    assert "CartPole" not in section.markdown
    row = next(line for line in section.markdown.splitlines() if "semi-gradient" in line)
    assert f"| {SEEDS} | -115.5 [" in row and "| " + ", ".join(["150"] * SEEDS) + " | -60 | -62 | 0.6 |" in row
    assert sum("| MountainCar-v0 |" in line for line in section.markdown.splitlines()) == 5  # DQN, β = 1, 0, 0.5, timeouts
    assert (tmp_path / "factors.png").stat().st_size > 20_000
