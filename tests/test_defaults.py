"""DBRM's defaults (docs/defaults.md): the study's network, the thesis's settings one argument away, old files."""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_dbrm import DBRM, DSBRM, PNormDBRM
from sb3_dbrm.common.heads import QHeadNetwork
from sb3_dbrm.common.thesis import DEFAULTS_STUDY_HYPERPARAMS, DUELING_EXPLORE_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.experiments.runs import build_model, model_kwargs
from sb3_dbrm.experiments.spec import load_spec
from sb3_dbrm.experiments.thesis_kwargs import thesis_settings
from sb3_dbrm.reports import defaults as rule

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "sb3_dbrm" / "experiments" / "specs"
# A model saved by sb3-dbrm 0.1.0 at its defaults (the thesis's settings): DBRM("MlpPolicy", "CartPole-v1", seed=0,
# learning_starts=100).learn(300), and its Q-values at OBSERVATIONS, as 0.1.0 computed them
OLD_MODEL = DATA / "dbrm_0.1_cartpole.zip"
OBSERVATIONS = np.array([[0.01, -0.02, 0.03, 0.04], [0.1, 0.2, -0.1, -0.3]], dtype=np.float32)
OLD_Q = np.array([[1.1815667, 1.1849831], [1.1478387, 1.1443108]], dtype=np.float32)


def q_values(model: DBRM) -> np.ndarray:
    with th.no_grad():
        return model.policy.q_net(th.as_tensor(OBSERVATIONS)).numpy()


@pytest.mark.parametrize("algo_class", [DBRM, DSBRM])
def test_the_defaults_are_the_studys_winner(algo_class):
    # docs/defaults.md's stage-2 winner, `de_batch128`: a dueling head on the thesis's trunk, deepq's ε schedule and
    # minibatches of 128, confirmed on held-out seeds (results/defaults2/REPORT.md)
    model = algo_class("MlpPolicy", "CartPole-v1", seed=0)
    q_net = model.policy.q_net
    assert isinstance(q_net, QHeadNetwork) and q_net.net_arch == [64, 64] and model.policy.activation_fn is nn.Tanh
    assert q_net.dueling and q_net.head_net_arch == [] and q_net.head_init == "glorot"
    assert (model.exploration_initial_eps, model.exploration_final_eps, model.exploration_fraction) == (1.0, 0.02, 0.1)
    assert model.batch_size == 128
    # DBRM stays DBRM: the full gradient through the next-state max
    assert model.residual_weight == 1.0
    # the rest is the thesis's training settings
    for key in ("learning_rate", "buffer_size", "learning_starts", "gamma", "train_freq", "gradient_steps"):
        assert getattr(model, key) == getattr(algo_class("MlpPolicy", "CartPole-v1", **THESIS_HYPERPARAMS), key), key


@pytest.mark.parametrize("algo_class", [DBRM, DSBRM])
def test_the_defaults_train_as_the_winners_settings_written_out(algo_class):
    # what the confirmation ran (DEFAULTS_STUDY_HYPERPARAMS given explicitly) is what the defaults train, bit for bit
    short = dict(learning_starts=100)
    implicit = algo_class("MlpPolicy", "CartPole-v1", seed=3, **short).learn(300)
    explicit = algo_class("MlpPolicy", "CartPole-v1", seed=3, **{**DEFAULTS_STUDY_HYPERPARAMS, **short}).learn(300)
    for name, tensor in explicit.policy.state_dict().items():
        assert th.equal(implicit.policy.state_dict()[name], tensor), name
    # the stage-2 candidate's settings, as the screening's fleet runs and the confirmation built them
    assert {**DUELING_EXPLORE_HYPERPARAMS, **rule.STAGE2_CANDIDATES["de_batch128"]} == DEFAULTS_STUDY_HYPERPARAMS


def test_pnorm_dbrm_keeps_the_thesis_settings_which_the_study_did_not_change():
    model = PNormDBRM("MlpPolicy", "CartPole-v1", seed=0)
    assert type(model.policy.q_net) is QNetwork and model.policy.net_arch == [64, 64]
    assert (model.exploration_initial_eps, model.exploration_final_eps, model.exploration_fraction) == (0.1, 0.02, 1.0)
    assert model.batch_size == 32 and model.p == 10.0


@pytest.mark.parametrize("algo_class", [DBRM, DSBRM])
def test_stage_1s_winner_is_one_argument_away_and_is_dbrm(algo_class):
    model = algo_class("MlpPolicy", "CartPole-v1", seed=0, **DUELING_EXPLORE_HYPERPARAMS)
    q_net = model.policy.q_net
    assert isinstance(q_net, QHeadNetwork) and q_net.dueling and model.batch_size == 32
    assert model.residual_weight == 1.0
    # the winner's settings are the study's spec's (the fleet's runs of candidate dueling_explore)
    spec = load_spec(str(SPECS / "defaults_dueling_explore.yml"))
    _, kwargs = model_kwargs(spec.runs[0].hyperparams)
    for key, value in DUELING_EXPLORE_HYPERPARAMS.items():
        assert kwargs[key] == value, key


def test_the_thesis_settings_are_one_argument_away_and_train_as_0_1_did():
    model = DBRM("MlpPolicy", "CartPole-v1", seed=0, **{**THESIS_HYPERPARAMS, "learning_starts": 100})
    assert type(model.policy.q_net) is QNetwork  # SB3's own network: no head
    assert (model.exploration_initial_eps, model.exploration_final_eps, model.exploration_fraction) == (0.1, 0.02, 1.0)
    assert model.batch_size == 32
    model.learn(300)
    old = DBRM.load(OLD_MODEL, device="cpu")
    # the same 200 updates from the same seed as 0.1.0's defaults: float32 arithmetic of the same kernels
    for name, tensor in old.policy.state_dict().items():
        th.testing.assert_close(model.policy.state_dict()[name], tensor, rtol=0, atol=1e-5, msg=name)


def test_given_policy_kwargs_replace_the_default_network():
    model = DBRM("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[32]))
    assert type(model.policy.q_net) is QNetwork and model.policy.net_arch == [32]
    dueling = DBRM("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=[32], dueling=True)).policy.q_net
    assert isinstance(dueling, QHeadNetwork) and dueling.dueling and dueling.head_init == "torch"


def test_a_model_saved_by_0_1_loads_with_its_network_and_keeps_training():
    model = DBRM.load(OLD_MODEL, device="cpu", env=gym.make("CartPole-v1"))
    assert type(model.policy.q_net) is QNetwork and model.policy_kwargs == {}
    np.testing.assert_allclose(q_values(model), OLD_Q, rtol=1e-6, atol=0)
    before = [param.detach().clone() for param in model.policy.parameters()]
    model.learn(100, reset_num_timesteps=False)
    moved = max(
        float((param.detach() - old).abs().max()) for param, old in zip(model.policy.parameters(), before, strict=True)
    )
    assert 1e-6 < moved < 1.0, moved  # 100 more updates at lr 5e-4 move the weights, and not wildly


def test_a_saved_default_model_rebuilds_its_dueling_network(tmp_path):
    model = DBRM("MlpPolicy", "CartPole-v1", seed=1, learning_starts=50).learn(100)
    model.save(tmp_path / "model.zip")
    loaded = DBRM.load(tmp_path / "model.zip", device="cpu")
    assert isinstance(loaded.policy.q_net, QHeadNetwork) and loaded.policy.q_net.dueling
    np.testing.assert_array_equal(q_values(loaded), q_values(model))


@pytest.mark.parametrize("algo", ["dbrm", "pnorm_dbrm", "dsbrm"])
def test_a_reproduction_spec_that_leaves_settings_out_builds_the_thesis_algorithm(tmp_path, algo):
    # the committed specs' `dbrm: {}`: the thesis's DBRM, whatever the class defaults
    model = build_model(algo, {}, "CartPole-v1", 0.0, 0, tmp_path)
    assert type(model.policy.q_net) is QNetwork
    assert (model.exploration_initial_eps, model.exploration_fraction) == (0.1, 1.0)
    reference = {"dbrm": DBRM, "pnorm_dbrm": PNormDBRM, "dsbrm": DSBRM}[algo]
    same = reference("MlpPolicy", "CartPole-v1", seed=0, **THESIS_HYPERPARAMS)
    for name, tensor in same.policy.state_dict().items():
        assert th.equal(model.policy.state_dict()[name], tensor), name


def test_thesis_settings_leave_q_learning_as_given():
    from stable_baselines3 import DQN

    assert thesis_settings(DQN, {"learning_rate": 1e-3}) == {"learning_rate": 1e-3}
    assert thesis_settings(DBRM, {"learning_rate": 1e-3}) == {**THESIS_HYPERPARAMS, "learning_rate": 1e-3}


# ---- the rule (docs/defaults.md) -------------------------------------------------------------------------------


def scores(table: dict[str, dict[str, list[float]]], algo: str = "dbrm") -> pd.DataFrame:
    rows = [
        dict(candidate=candidate, algo=algo, env=env, seed=seed, score=value)
        for candidate, envs in table.items()
        for env, values in envs.items()
        for seed, value in enumerate(values)
    ]
    return pd.DataFrame(rows)


def cells(cartpole: float, acrobot_learned: int, mountaincar: float = -200.0) -> dict[str, list[float]]:
    return {
        "CartPole-v1": [cartpole] * 10,
        "Acrobot-v1": [-100.0] * acrobot_learned + [-500.0] * (10 - acrobot_learned),
        "MountainCar-v0": [mountaincar] * 10,
    }


def test_the_rule_takes_the_best_admissible_candidate():
    summary = rule.summarize(
        scores({"thesis": cells(300, 1), "dueling": cells(400, 9), "dueling_explore": cells(450, 10, -130)})
    )
    choice = rule.choose(summary)
    assert choice.admissible == {"thesis": False, "dueling": True, "dueling_explore": True}
    assert choice.winner == "dueling_explore" and choice.met_bar


def test_the_rule_breaks_a_near_tie_toward_fewer_changes():
    summary = rule.summarize(scores({"thesis": cells(300, 1), "dueling": cells(400, 10), "dueling_explore": cells(410, 10)}))
    choice = rule.choose(summary)
    assert abs(choice.mean_normalized["dueling"] - choice.mean_normalized["dueling_explore"]) < rule.TIE
    assert choice.winner == "dueling"


def test_the_rule_refuses_a_candidate_that_costs_cartpole():
    # 9 of 10 Acrobot learners, but CartPole 30 below the thesis's (the margin is 22.65)
    summary = rule.summarize(scores({"thesis": cells(300, 1), "dueling": cells(270, 9), "dueling_explore": cells(300, 8)}))
    choice = rule.choose(summary)
    assert not choice.admissible["dueling"] and "fails" in choice.reasons["dueling"]
    # none admissible (rule 3): the most Acrobot learners, reported as not meeting the bar
    assert choice.winner == "dueling" and not choice.met_bar


def test_the_normalized_score_runs_from_random_play_to_the_threshold():
    summary = rule.summarize(scores({"thesis": {"Acrobot-v1": [-500.0] * 4 + [-100.0] * 4}}))
    (row,) = summary.itertuples()
    assert row.iqm == -300.0 and row.normalized == 0.5 and row.learned == 4 and row.n == 8


def test_the_readme_table_is_the_committed_confirmation():
    readme = (ROOT / "README.md").read_text()
    start, end = "<!-- defaults-table:start -->\n", "<!-- defaults-table:end -->"
    table = readme[readme.index(start) + len(start) : readme.index(end)].strip().splitlines()
    assert table == rule.confirm_lines(pd.read_csv(ROOT / "results" / "defaults2" / "confirm.csv"))


# ---- stage 2's rule (docs/defaults.md, stage 2) -----------------------------------------------------------------


def stage2_cells(cartpole: float, acrobot_learned: int) -> dict[str, list[float]]:
    return {"CartPole-v1": [cartpole] * 10, "Acrobot-v1": [-90.0] * acrobot_learned + [-500.0] * (20 - acrobot_learned)}


def stage2_summary(**learned: tuple[float, int]) -> pd.DataFrame:
    table = {name: stage2_cells(*learned.get(name, (300.0, 16))) for name in rule.STAGE2_CANDIDATES}
    return rule.summarize(scores(table))


def test_stage2_takes_the_most_acrobot_learners_among_the_admissible():
    summary = stage2_summary(de_batch128=(300.0, 18), de_huber=(300.0, 19), de_batch128_huber=(100.0, 20))
    choice = rule.choose_stage2(summary, thesis_cartpole_iqm=179.1)
    # 20 of 20 learned, but CartPole 100 is below 179.1 - 22.65: not admissible
    assert choice.admissible == {"dueling_explore": False, "de_batch128": True, "de_huber": True, "de_batch128_huber": False}
    assert choice.winner == "de_huber" and choice.met_bar
    assert "fails" in choice.reasons["de_batch128_huber"] and "16 of 20" in choice.reasons["dueling_explore"]


def test_stage2_breaks_a_tie_toward_fewer_changes_and_admits_no_one_below_18_of_20():
    summary = stage2_summary(de_huber=(300.0, 19), de_batch128_huber=(300.0, 19))
    assert rule.choose_stage2(summary, 179.1).winner == "de_huber"
    summary = stage2_summary(de_batch128=(300.0, 17))
    choice = rule.choose_stage2(summary, 179.1)
    assert not choice.met_bar and not any(choice.admissible.values())
    # a cell short of its planned runs is refused: 17 of 18 would pass a 90% bar, not the rule's 18 of 20
    short = summary.copy()
    short.loc[(short["candidate"] == "de_huber") & (short["env"] == "Acrobot-v1"), "n"] = 18
    with pytest.raises(ValueError, match="de_huber on Acrobot-v1: 18 runs, the rule is for 20"):
        rule.choose_stage2(short, 179.1)


def test_stage2_candidates_are_dueling_explore_with_one_change_each():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import defaults_stage2
    finally:
        sys.path.pop(0)
    assert [defaults_stage2.candidate_of(batch, loss) for batch, loss in [(32, "squared"), (128, "huber")]] == [
        "dueling_explore",
        "de_batch128_huber",
    ]
    kwargs = defaults_stage2.winner_kwargs("de_batch128")
    assert kwargs == {**DUELING_EXPLORE_HYPERPARAMS, "batch_size": 128}
    assert DBRM("MlpPolicy", "CartPole-v1", **kwargs).residual_weight == 1.0  # DBRM, not a residual algorithm
    # each sweep's runs are the candidates' (the spec's loss, the grid's batch sizes) with dueling_explore's rest
    for sweep, loss in defaults_stage2.SWEEPS.items():
        for run in load_spec(str(SPECS / f"{sweep}.yml")).runs:
            name = defaults_stage2.candidate_of(run.hyperparams["batch_size"], run.hyperparams["loss"])
            assert name in rule.STAGE2_CANDIDATES and run.hyperparams["loss"] == loss


@pytest.mark.parametrize("algo", ["dbrm", "pnorm_dbrm", "dsbrm"])
def test_the_zoo_default_file_trains_the_class_defaults(algo, tmp_path):
    import argparse

    from sb3_dbrm.zoo import ZooExperimentManager, hyperparams_path

    manager = ZooExperimentManager(
        argparse.Namespace(),
        algo,
        "Acrobot-v1",
        str(tmp_path / "logs"),
        eval_freq=-1,
        seed=0,
        verbose=0,
        config=str(hyperparams_path(algo)),
    )
    model, _ = manager.setup_experiment()
    try:
        reference = {"dbrm": DBRM, "pnorm_dbrm": PNormDBRM, "dsbrm": DSBRM}[algo]("MlpPolicy", "Acrobot-v1", seed=0)
        assert manager.n_timesteps == 100_000
        for key in ("learning_rate", "buffer_size", "learning_starts", "batch_size", "gamma", "exploration_fraction"):
            assert getattr(model, key) == getattr(reference, key), key
        assert (model.exploration_initial_eps, model.exploration_final_eps) == (
            reference.exploration_initial_eps,
            reference.exploration_final_eps,
        )
        assert type(model.policy.q_net) is type(reference.policy.q_net)
        assert model.policy_kwargs == reference.policy_kwargs
    finally:
        model.get_env().close()


def test_stage2b_scores_pnorm_dbrm_on_its_own_two_envs():
    def rows(cartpole: float, acrobot_learned: int) -> dict[str, list[float]]:
        return stage2_cells(cartpole, acrobot_learned)

    summary = rule.summarize(scores({"thesis": rows(150.0, 0), "de_batch128": rows(140.0, 10)}, algo="pnorm_dbrm"))
    takes, why = rule.takes_winner(summary, "pnorm_dbrm", "de_batch128", ("CartPole-v1", "Acrobot-v1"))
    assert takes and "CartPole IQM 140.0 against 150.0 - 22.7" in why
    # 30 below the thesis row on CartPole: kept, whatever Acrobot says
    summary = rule.summarize(scores({"thesis": rows(170.0, 0), "de_batch128": rows(140.0, 20)}, algo="pnorm_dbrm"))
    assert not rule.takes_winner(summary, "pnorm_dbrm", "de_batch128", ("CartPole-v1", "Acrobot-v1"))[0]
    # CartPole passes, but the mean normalized score is below the thesis row's: kept
    summary = rule.summarize(scores({"thesis": rows(170.0, 12), "de_batch128": rows(165.0, 4)}, algo="pnorm_dbrm"))
    assert not rule.takes_winner(summary, "pnorm_dbrm", "de_batch128", ("CartPole-v1", "Acrobot-v1"))[0]
    # the three envs of stage 1 need MountainCar's rows, which stage 2b does not run
    with pytest.raises(ValueError, match="MountainCar-v0"):
        rule.takes_winner(summary, "pnorm_dbrm", "de_batch128")


@pytest.mark.parametrize("algo, algo_class", [("dbrm", DBRM), ("dsbrm", DSBRM), ("pnorm_dbrm", PNormDBRM)])
def test_the_zoos_fleet_engine_trains_the_class_defaults_of_a_default_file(algo, algo_class):
    # `--engine fleet` (tuning, heldout) builds its fleet from the same YAML entry as `--engine sb3`: the SB3 class's
    # own defaults for every key the entry leaves out, the default network included (not the bare fleet's thesis's)
    import yaml

    from sb3_dbrm.fleet import Fleet
    from sb3_dbrm.fleet.settings import make_member_env
    from sb3_dbrm.zoo import hyperparams_path
    from sb3_dbrm.zoo.fleet_trials import fleet_hyperparams

    entry = dict(yaml.safe_load(hyperparams_path(algo).read_text())["Acrobot-v1"])
    entry.pop("n_timesteps")
    seeds = [0, 7]
    fleet = Fleet(algo, "Acrobot-v1", seeds=seeds, device="cpu", **fleet_hyperparams(algo, entry, "test"))
    for k, seed in enumerate(seeds):
        member = fleet.member(k)
        sb3 = algo_class("MlpPolicy", make_member_env("Acrobot-v1"), seed=seed, device="cpu")
        assert type(member.q_net) is type(sb3.q_net) and member.policy_kwargs == sb3.policy_kwargs
        for key in ("batch_size", "learning_rate", "exploration_fraction", "exploration_initial_eps", "learning_starts"):
            assert getattr(member, key) == getattr(sb3, key), key
        for mine, theirs in zip(member.q_net.parameters(), sb3.q_net.parameters(), strict=True):
            th.testing.assert_close(mine, theirs, rtol=0, atol=0)
