"""The spec's keys of the factor study: the training episodes' time limit, Double DQN, the Q-head's options."""

import pytest
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_dbrm import DBRM, DoubleDQN
from sb3_dbrm.common.heads import QHeadNetwork, QHeadPolicy
from sb3_dbrm.experiments import SpecError, parse_spec
from sb3_dbrm.experiments.runs import build_model, model_kwargs

TINY = dict(learning_starts=50, buffer_size=1_000)
HEAD = {"net_arch": [64, 64], "activation_fn": "tanh", "dueling": True, "head_net_arch": [256], "head_activation_fn": "relu"}


def spec(**changes) -> dict:
    raw = {
        "name": "tiny",
        "n_timesteps": 150,
        "n_evals": 3,
        "eval_episodes": 3,
        "grid": {"algo": ["dqn", "dbrm"], "env": ["MountainCar-v0"], "seed": [0]},
        "hyperparams": {"dqn": TINY, "dbrm": TINY},
    }
    raw.update(changes)
    return raw


def test_max_episode_steps_reaches_every_run_and_stays_out_of_configs_without_it():
    runs = parse_spec(spec(max_episode_steps=1_000)).runs
    assert [run.max_episode_steps for run in runs] == [1_000, 1_000]
    assert all(run.to_dict()["max_episode_steps"] == 1_000 for run in runs)
    # the run ids do not change; nor do the configs of specs without the key (finished runs' config.json match)
    default = parse_spec(spec()).runs
    assert [run.run_id for run in runs] == [run.run_id for run in default]
    assert [run.max_episode_steps for run in default] == [None, None]
    assert all("max_episode_steps" not in run.to_dict() for run in default)
    assert parse_spec(spec(max_episode_steps=None)).runs == default


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"max_episode_steps": 0}, "max_episode_steps: expected an integer >= 1, got 0"),
        ({"max_episode_steps": 2.5}, "max_episode_steps: expected an integer >= 1, got 2.5"),
        ({"max_episode_steps": "1000"}, "max_episode_steps: expected an integer >= 1, got '1000'"),
        ({"max_episode_steps": True}, "max_episode_steps: expected an integer >= 1, got True"),
        (
            {"max_episode_steps": 1_000, "mode": "offline", "dataset": {"n_steps": 100}},
            "max_episode_steps: only for mode: online",
        ),
        (
            {"hyperparams": {"dbrm": {"policy_kwargs": {"head_activation_fn": "swish"}}}},
            "head_activation_fn: unknown activation",
        ),
        (
            {"hyperparams": {"dbrm": {"policy_kwargs": {"head_net_arch": [256, 0]}}}},
            "head_net_arch: expected a list of positive",
        ),
        ({"hyperparams": {"dbrm": {"policy_kwargs": {"head_net_arch": 256}}}}, "head_net_arch: expected a list of positive"),
        ({"hyperparams": {"dqn": {"policy_kwargs": {"dueling": "yes"}}}}, "dqn.policy_kwargs.dueling: expected true or false"),
        (
            {"hyperparams": {"dqn": {"policy_kwargs": {"head_init": "he"}}}},
            "head_init: unknown initialization 'he'; allowed values: torch, glorot",
        ),
        (
            {"hyperparams": {"dqn": {"policy": "CnnPolicy", "policy_kwargs": {"dueling": True}}}},
            "dqn.policy_kwargs.dueling: for dqn the Q-head options need policy MlpPolicy",
        ),
        (
            {"grid": {"algo": ["double_dqn"], "env": ["MountainCar-v0"], "residual_weight": [0.5]}},
            "grid.residual_weight: not a hyperparameter of double_dqn",
        ),
    ],
)
def test_bad_values_are_spec_errors(changes, message):
    with pytest.raises(SpecError) as error:
        parse_spec(spec(**changes))
    assert message in str(error.value)


def test_double_dqn_is_an_algorithm_of_the_grid():
    raw = spec(grid={"algo": ["double_dqn"], "env": ["MountainCar-v0"], "seed": [3]}, hyperparams={"double_dqn": TINY})
    (run,) = parse_spec(raw).runs
    assert run.run_id == "double_dqn_MountainCar-v0_noise0.0_seed3"
    with pytest.raises(SpecError, match=r"hyperparams\.double_dqn: unknown hyperparameter 'p' for double_dqn"):
        parse_spec(spec(grid=raw["grid"], hyperparams={"double_dqn": {"p": 6}}))


def test_head_options_by_name_build_the_head_for_every_algorithm(tmp_path):
    hyperparams = {**TINY, "policy_kwargs": {**HEAD, "head_init": "glorot"}}
    raw = spec(grid={"algo": ["dqn", "double_dqn", "dbrm"], "env": ["MountainCar-v0"]})
    raw["hyperparams"] = dict.fromkeys(raw["grid"]["algo"], hyperparams)
    runs = parse_spec(raw).runs
    _, kwargs = model_kwargs(runs[0].hyperparams)
    assert kwargs["policy_kwargs"]["activation_fn"] is nn.Tanh and kwargs["policy_kwargs"]["head_activation_fn"] is nn.ReLU
    for run in runs:
        model = build_model(run.algo, run.hyperparams, run.env_id, 0.0, 0, tmp_path / run.algo)
        assert isinstance(model.policy, QHeadPolicy), run.algo  # SB3's DQN too: QHeadPolicy in place of its MlpPolicy
        q_net = model.policy.q_net
        assert isinstance(q_net, QHeadNetwork) and q_net.dueling and q_net.head_net_arch == [256]
        assert q_net.head_activation_fn is nn.ReLU and q_net.head_init == "glorot"
        assert isinstance(model, {"dqn": object, "double_dqn": DoubleDQN, "dbrm": DBRM}[run.algo])
    # without head options, SB3's DQN keeps its own policy and network
    (plain,) = [run for run in parse_spec(spec()).runs if run.algo == "dqn"]
    model = build_model(plain.algo, plain.hyperparams, plain.env_id, 0.0, 0, tmp_path / "plain")
    assert type(model.policy) is DQNPolicy and type(model.policy.q_net) is QNetwork


def test_head_ablation_spec_takes_the_deepq_head_apart_one_piece_at_a_time():
    from importlib import resources

    import yaml

    from sb3_dbrm.common.heads import BASELINES_Q_HEAD
    from sb3_dbrm.experiments.fleet_runs import fleet_supports, group_runs

    text = resources.files("sb3_dbrm.experiments").joinpath("specs", "factors_head_ablation.yml").read_text()
    spec = parse_spec(yaml.safe_load(text))
    variants = [dict(kwargs) for kwargs in spec.raw["grid"]["policy_kwargs"]]
    assert len(spec.runs) == 10 * len(variants) and all(fleet_supports(run) for run in spec.runs)
    assert len(group_runs(spec.runs)) == len(variants)  # one fleet of 10 seeds per variant
    full = {"dueling": True, "head_net_arch": [256], "head_activation_fn": "relu", "head_init": "glorot"}
    assert full.keys() == BASELINES_Q_HEAD.keys()
    for variant in variants:
        assert variant.pop("net_arch") == [64, 64] and variant.pop("activation_fn") == "tanh"
        changed = {key for key in full if key in variant and variant[key] != full[key]}
        assert changed, f"{variant} is the full head"


def test_a_grid_key_named_like_a_results_column_is_refused():
    # `loss` is a DBRM hyperparameter, and also the results table's mean training loss, which would overwrite it
    grid = {"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0], "loss": ["squared", "huber"]}
    with pytest.raises(SpecError, match=r"grid\.loss: a column of the results table has this name"):
        parse_spec(spec(grid=grid))
    # as a hyperparameter it reaches the runs, and a grid key with a free name still becomes a column
    grid = {"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0], "batch_size": [32, 64]}
    runs = parse_spec(spec(grid=grid, hyperparams={"dbrm": {"loss": "huber"}})).runs
    assert [run.hyperparams["loss"] for run in runs] == ["huber", "huber"]
    assert [run.extra for run in runs] == [{"batch_size": 32}, {"batch_size": 64}]
