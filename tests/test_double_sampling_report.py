"""DSBRM in the noise sweep: the claims on synthetic results whose verdicts are known, and a tiny real sweep."""

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.experiments import reproduce, settings
from sb3_dbrm.reports.claims import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED, decide
from sb3_dbrm.reports.double_sampling import double_sampling_claims, double_sampling_table
from sb3_dbrm.reports.thesis import BREAKDOWN

MAIN, SUPPORT = (
    "(ours) DBRM's degradation with noise is the double-sampling bias: DSBRM degrades no faster than Q-learning",
    "(ours) DBRM degrades with noise faster than DSBRM",
)
BEYOND = "(ours) the thesis's §4.2 claim beyond MountainCar: DBRM degrades with noise faster than Q-learning"


def _finals(returns: dict[tuple[str, str, float], float], seeds: int = 10) -> pd.DataFrame:
    """One final evaluation per (env, algo, noise level, seed), the return given plus a little seed noise."""
    rng = np.random.default_rng(0)
    rows = [
        dict(
            run_id=f"{algo}_{env}_{level}_{seed}",
            algo=algo,
            env=env,
            noise_level=level,
            seed=seed,
            timestep=1000,
            mc_return=value + rng.normal(0, 3),
        )
        for (env, algo, level), value in returns.items()
        for seed in range(seeds)
    ]
    return pd.DataFrame(rows)


def _cartpole(dsbrm_at_04: float) -> dict[tuple[str, str, float], float]:
    return {
        ("CartPole-v1", "dqn", 0.0): 300.0,
        ("CartPole-v1", "dqn", 0.4): 250.0,
        ("CartPole-v1", "dbrm", 0.0): 300.0,
        ("CartPole-v1", "dbrm", 0.4): 120.0,
        ("CartPole-v1", "dsbrm", 0.0): 300.0,
        ("CartPole-v1", "dsbrm", 0.4): dsbrm_at_04,
    }


NOBODY_LEARNS = {("MountainCar-v0", algo, level): -200.0 for algo in ("dqn", "dbrm", "dsbrm") for level in (0.0, 0.4)}


def _verdicts(frame: pd.DataFrame) -> dict:
    claims = double_sampling_claims(frame, BREAKDOWN)
    verdicts = {claim.claim: claim for claim in decide(claims)}
    assert {claim.family for claim in verdicts.values() if claim.parts} <= {"ours"}
    return verdicts


def test_dsbrm_dropping_like_dqn_reproduces_and_an_env_where_nobody_learns_is_left_out():
    verdicts = _verdicts(_finals({**_cartpole(dsbrm_at_04=255.0), **NOBODY_LEARNS}))
    assert verdicts[MAIN].verdict == REPRODUCED
    assert verdicts[SUPPORT].verdict == REPRODUCED
    for claim in (verdicts[MAIN], verdicts[SUPPORT]):
        assert "CartPole-v1: reproduced" in claim.evidence
        assert "left out: MountainCar-v0 (at noise 0:" in claim.evidence


def test_the_thesis_noise_claim_beyond_mountaincar_compares_dbrm_with_q_learning_where_both_learn():
    # CartPole: DBRM drops 180, DQN 50; Acrobot: DBRM does not learn at noise 0, so it is left out; MountainCar is
    # the thesis's own claim (its family), not a part of this one
    acrobot = {("Acrobot-v1", "dbrm", 0.0): -500.0, ("Acrobot-v1", "dbrm", 0.4): -500.0}
    acrobot |= {("Acrobot-v1", "dqn", 0.0): -100.0, ("Acrobot-v1", "dqn", 0.4): -150.0}
    mountaincar = {("MountainCar-v0", algo, level): -120.0 for algo in ("dqn", "dbrm") for level in (0.0, 0.4)}
    verdict = _verdicts(_finals({**_cartpole(dsbrm_at_04=255.0), **acrobot, **mountaincar}))[BEYOND]
    assert verdict.verdict == REPRODUCED
    assert [part.claim for part in verdict.parts] == ["CartPole-v1"]
    assert "left out: Acrobot-v1 (at noise 0: DBRM -499.7" in verdict.evidence
    assert "MountainCar" not in verdict.evidence
    # DBRM dropping as DQN does: the claim is refuted (its drop is not larger by the margin)
    same = {**_cartpole(dsbrm_at_04=255.0), ("CartPole-v1", "dbrm", 0.4): 250.0}
    assert _verdicts(_finals(same))[BEYOND].verdict == NOT_REPRODUCED


def test_dsbrm_dropping_like_dbrm_refutes_the_explanation():
    verdicts = _verdicts(_finals(_cartpole(dsbrm_at_04=120.0)))
    assert verdicts[MAIN].verdict == NOT_REPRODUCED
    assert verdicts[SUPPORT].verdict == NOT_REPRODUCED  # DBRM's drop is DSBRM's: faster by the margin refuted


def test_with_no_env_where_both_learn_the_claims_are_inconclusive():
    verdicts = _verdicts(_finals(NOBODY_LEARNS))
    assert {claim.verdict for claim in verdicts.values()} == {INCONCLUSIVE}
    assert all("no env where both learn" in claim.evidence for claim in verdicts.values())


def test_the_table_puts_the_bias_term_beside_each_noise_level():
    frame = _finals(_cartpole(dsbrm_at_04=255.0), seeds=2)
    bias = frame[["run_id"]].assign(bias_term=np.where(frame["noise_level"] > 0, 0.5, 0.0), epsilon_dtmn=0.1)
    table = double_sampling_table(frame, bias)
    assert "| CartPole-v1 | DSBRM | 0.4 | 2 |" in table
    assert [line.split(" | ")[5] for line in table.splitlines()[2:]] == ["0 [0, 0]", "0.5 [0.5, 0.5]"] * 3


@pytest.mark.slow
def test_a_tiny_real_noise_sweep_end_to_end(tmp_path, monkeypatch, capsys):
    # three algorithms, noise 0 and 0.4, on MountainCar (the thesis's spec) and CartPole (ours), one seed, 200 steps
    tiny = {"n_timesteps": 200, "n_evals": 2, "eval_episodes": 2, "grid.seed": [0], "grid.noise_level": [0.0, 0.4]}
    tiny.update({f"hyperparams.{algo}.learning_starts": 100 for algo in ("dqn", "dbrm", "dsbrm")})
    profile = {"noise": tiny, "noise_envs": {**tiny, "grid.env": ["CartPole-v1"]}}
    monkeypatch.setitem(reproduce.PROFILES, "tiny", profile)
    monkeypatch.setitem(settings.PROFILE_BIAS_STATES, "tiny", 10)
    assert reproduce.main(["noise", "--profile", "tiny", "--out", str(tmp_path), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert MAIN in out and SUPPORT in out and BEYOND in out
    report = (tmp_path / "REPORT.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith(("| MountainCar-v0 | ", "| CartPole-v1 | "))]
    assert len(rows) == 2 * 3 * 2  # env x algo x noise level
    bias = {tuple(row.split(" | ")[:3]): float(row.split(" | ")[5].split()[0]) for row in rows}
    # no bias at noise 0 (deterministic dynamics), some under noise for every trained model
    assert all(value == 0.0 for (_, _, level), value in bias.items() if level == "0")
    assert all(value > 0.0 for (_, _, level), value in bias.items() if level == "0.4")
    assert (tmp_path / "noise_double_sampling.png").read_bytes()[:4] == b"\x89PNG"
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"mountaincar_noise", "noise_envs"}
    assert set(results["algo"]) == {"dqn", "dbrm", "dsbrm"}


def test_dsbrm_is_a_sweep_algorithm_online_only():
    from sb3_dbrm.experiments import SpecError, parse_spec

    spec = parse_spec({"n_timesteps": 100, "grid": {"algo": ["dsbrm"], "env": ["CartPole-v1"]}})
    assert spec.runs[0].algo == "dsbrm"
    offline = {
        "mode": "offline",
        "n_timesteps": 100,
        "dataset": {"n_steps": 100},
        "grid": {"algo": ["dsbrm"], "env": ["CartPole-v1"]},
    }
    with pytest.raises(SpecError, match="dsbrm needs a second next state"):
        parse_spec(offline)


def test_bias_terms_are_matched_to_runs_by_sweep_and_id():
    # the same run ids in two sweeps, with different bias terms: each final row takes its own sweep's
    frame = _finals(_cartpole(dsbrm_at_04=255.0), seeds=2)
    frames = pd.concat([frame.assign(sweep="a"), frame.assign(sweep="b", env="Acrobot-v1")], ignore_index=True)
    bias = pd.concat(
        [frame[["run_id"]].assign(sweep="a", bias_term=0.5), frame[["run_id"]].assign(sweep="b", bias_term=2.0)]
    ).assign(epsilon_dtmn=0.1)
    table = double_sampling_table(frames, bias)
    rows = [line.split(" | ") for line in table.splitlines()[2:]]
    assert {row[5] for row in rows if row[0] == "| CartPole-v1"} == {"0.5 [0.5, 0.5]"}
    assert {row[5] for row in rows if row[0] == "| Acrobot-v1"} == {"2 [2, 2]"}
    assert all(row[3] == "2" for row in rows)  # 2 seeds per cell, not 4
