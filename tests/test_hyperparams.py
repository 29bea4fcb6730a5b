"""The thesis's hyperparameter files: where they ship, the numbers of Section 4.1, and every entry builds a model."""

import argparse
from pathlib import Path

import gymnasium as gym
import pytest
import rl_zoo3
import yaml
from rl_zoo3 import ALGOS
from torch import nn

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.zoo import HYPERPARAMS_DIR, ZooConfigError, ZooExperimentManager, hyperparams_path
from sb3_dbrm.zoo.validation import check_entry

# the thesis's files: file name -> the algorithm it trains
THESIS_FILES = {"dbrm_thesis": "dbrm", "pnorm_dbrm_thesis": "pnorm_dbrm", "dsbrm_thesis": "dsbrm", "dqn": "dqn"}
# the class defaults' files (the zoo's default for the algorithm of the same name)
DEFAULT_FILES = ("dbrm", "pnorm_dbrm", "dsbrm")
DEFAULT_BUDGETS = {"CartPole-v1": 50_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000}
CLASSIC_IDS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0")
NOISY_IDS = ("sb3_dbrm/NoisyCartPole-v1", "sb3_dbrm/NoisyAcrobot-v1", "sb3_dbrm/NoisyMountainCar-v0")

# Section 4.1 of the thesis, the same for every algorithm and env
THESIS_SETTINGS = {
    "policy": "MlpPolicy",
    "policy_kwargs": "dict(net_arch=[64, 64], activation_fn=nn.Tanh)",
    "learning_rate": 5e-4,
    "batch_size": 32,
    "buffer_size": 50_000,
    "gamma": 0.99,
    "learning_starts": 1_000,
    "exploration_initial_eps": 0.1,
    "exploration_final_eps": 0.02,
    "exploration_fraction": 1.0,
    "train_freq": 1,
    "gradient_steps": 1,
    "max_grad_norm": 10,
}
ALGO_SETTINGS = {
    "dbrm_thesis": {"loss": "squared"},
    "pnorm_dbrm_thesis": {"p": 10.0},
    "dsbrm_thesis": {},
    "dqn": {"target_update_interval": 500, "tau": 1.0},
}


def load(algo: str) -> dict:
    with open(hyperparams_path(algo)) as file:
        return yaml.safe_load(file)


def env_params(env_ids: tuple[str, ...]) -> list:
    """Env ids as pytest params, the unregistered ones skipped (the noisy ids come with sb3_dbrm.envs)."""
    return [
        pytest.param(env_id, marks=pytest.mark.skipif(env_id not in gym.registry, reason=f"{env_id} is not registered"))
        for env_id in env_ids
    ]


def test_files_ship_inside_the_package():
    assert Path(__import__("sb3_dbrm").__file__).resolve().parent / "hyperparams" == HYPERPARAMS_DIR
    assert sorted(path.stem for path in HYPERPARAMS_DIR.glob("*.yml")) == sorted([*THESIS_FILES, *DEFAULT_FILES, "dbrm_tuned"])
    # In a clone of the repository, the top-level hyperparams/ is the same folder
    top_level = Path(__file__).resolve().parent.parent / "hyperparams"
    if top_level.exists():
        assert top_level.resolve() == HYPERPARAMS_DIR
    with pytest.raises(
        ValueError, match="there are: dbrm, dbrm_thesis, dbrm_tuned, dqn, dsbrm, dsbrm_thesis, pnorm_dbrm, pnorm_dbrm_thesis"
    ):
        hyperparams_path("ppo")


@pytest.mark.parametrize("algo", THESIS_FILES)
def test_file_covers_the_thesis_envs_and_says_where_numbers_come_from(algo):
    assert set(load(algo)) == {*CLASSIC_IDS, *NOISY_IDS}
    header = hyperparams_path(algo).read_text().split("\n\n")[0]
    assert all(line.startswith("#") for line in header.splitlines())
    for reference in ("4.1.2", "4.1.3", "4.1.4", "Our choices", "n_timesteps", "max_grad_norm"):
        assert reference in header


@pytest.mark.parametrize("algo", THESIS_FILES)
@pytest.mark.parametrize("env_id", CLASSIC_IDS + NOISY_IDS)
def test_entries_hold_the_thesis_settings(algo, env_id):
    entry = load(algo)[env_id]
    expected = {**THESIS_SETTINGS, **ALGO_SETTINGS[algo]}
    assert {key: entry[key] for key in expected} == expected
    # n_timesteps is ours (the thesis's run lengths are ambiguous); the rest is all there is
    assert entry["n_timesteps"] == 100_000
    assert set(entry) == {*expected, "n_timesteps"}
    if algo != "dqn":
        assert "tau" not in entry and "target_update_interval" not in entry


@pytest.mark.parametrize("name", [*THESIS_FILES, *DEFAULT_FILES])
def test_entries_pass_the_zoo_checks(name):
    algo = THESIS_FILES.get(name, name)
    for env_id, entry in load(name).items():
        check_entry(algo, ALGOS[algo], entry, f"{name} on {env_id}")


@pytest.mark.parametrize("algo", DEFAULT_FILES)
def test_default_files_take_the_class_defaults_at_the_users_budgets(algo):
    entries = load(algo)
    assert set(entries) == {*CLASSIC_IDS, *NOISY_IDS}
    for env_id, entry in entries.items():
        # nothing but the policy and the budget: every hyperparameter is the class default
        assert entry == {"policy": "MlpPolicy", "n_timesteps": DEFAULT_BUDGETS[env_id.split("/Noisy")[-1]]}, env_id


def test_checks_accept_rl_zoo3s_own_files():
    """No false alarms: every entry of rl-zoo3's hyperparameter files passes the key and type checks."""
    checked = 0
    for path in sorted((Path(rl_zoo3.__file__).parent / "hyperparams").glob("*.yml")):
        algo = path.stem
        if algo not in ALGOS:  # her.yml: HER is a replay buffer, not an algorithm
            continue
        for env_id, entry in yaml.safe_load(path.read_text()).items():
            if (algo, env_id) == ("ppo_lstm", "default"):
                # rl-zoo3's own slip: RecurrentPPO has no "MlpPolicy", its constructor would refuse it too
                with pytest.raises(ZooConfigError, match="unknown policy 'MlpPolicy'"):
                    check_entry(algo, ALGOS[algo], dict(entry), env_id)
                continue
            check_entry(algo, ALGOS[algo], dict(entry), f"{algo} on {env_id}")
            checked += 1
    assert checked > 200


@pytest.mark.parametrize("name", THESIS_FILES)
@pytest.mark.parametrize("env_id", env_params(CLASSIC_IDS + NOISY_IDS))
def test_every_entry_builds_a_model(name, env_id, tmp_path):
    algo = THESIS_FILES[name]
    manager = ZooExperimentManager(
        argparse.Namespace(),
        algo,
        env_id,
        str(tmp_path / "logs"),
        eval_freq=-1,
        seed=0,
        verbose=0,
        config=str(hyperparams_path(name)),
    )
    model, _ = manager.setup_experiment()
    try:
        assert isinstance(model, ALGOS[algo])
        assert model.get_env().envs[0].spec.id == env_id
        assert manager.n_timesteps == 100_000
        assert (model.batch_size, model.buffer_size, model.learning_starts, model.gamma) == (32, 50_000, 1_000, 0.99)
        assert model.learning_rate(1.0) == pytest.approx(5e-4)
        assert model.exploration_schedule(1.0) == pytest.approx(0.1)
        assert model.exploration_schedule(0.0) == pytest.approx(0.02)
        layers = list(model.q_net.q_net)
        assert [layer.out_features for layer in layers if isinstance(layer, nn.Linear)][:2] == [64, 64]
        assert sum(isinstance(layer, nn.Tanh) for layer in layers) == 2
        if algo == "dqn":
            assert (model.target_update_interval, model.tau) == (500, 1.0)
        else:
            assert isinstance(model, DBRM) and model.target_update_interval is None
            assert model.loss == "squared"
            if algo == "pnorm_dbrm":
                assert isinstance(model, PNormDBRM) and model.p == 10.0
    finally:
        model.get_env().close()


# rl-zoo3's tuned-DQN budgets, which the tuned profile is compared at
TUNED_BUDGETS = {"CartPole-v1": 50_000, "Acrobot-v1": 100_000, "MountainCar-v0": 120_000}


def test_tuned_profile_is_the_thesis_entry_with_the_searched_parameters_over_it():
    text = hyperparams_path("dbrm_tuned").read_text()
    header = text.split("\n\n")[0]
    assert all(line.startswith("#") for line in header.splitlines())
    assert "-optimize" in header and "export_tuned.py" in header and "benchmarks/tuned.py" in header
    tuned, thesis = yaml.safe_load(text), load("dbrm_thesis")
    assert set(tuned) == set(TUNED_BUDGETS)
    for env_id, entry in tuned.items():
        check_entry("dbrm", ALGOS["dbrm"], dict(entry), f"dbrm_tuned on {env_id}")
        assert entry["n_timesteps"] == TUNED_BUDGETS[env_id]
        assert set(entry) == {*thesis[env_id], "residual_weight"}
        # what the search does not sample keeps the thesis's value
        for key in ("policy", "buffer_size", "learning_starts", "gamma", "max_grad_norm", "loss"):
            assert entry[key] == thesis[env_id][key]
        assert 0.0 <= entry["residual_weight"] <= 1.0 and 1 <= entry["gradient_steps"] <= entry["train_freq"]
        # the trial behind each entry is named above it
        assert f"# study dbrm-{env_id}: trial " in text


@pytest.mark.parametrize("env_id", list(TUNED_BUDGETS))
def test_tuned_entries_build_a_model(env_id, tmp_path):
    entry = yaml.safe_load(hyperparams_path("dbrm_tuned").read_text())[env_id]
    manager = ZooExperimentManager(
        argparse.Namespace(),
        "dbrm",
        env_id,
        str(tmp_path / "logs"),
        eval_freq=-1,
        seed=0,
        verbose=0,
        config=str(hyperparams_path("dbrm_tuned")),
    )
    model, _ = manager.setup_experiment()
    try:
        assert isinstance(model, DBRM) and manager.n_timesteps == TUNED_BUDGETS[env_id]
        assert model.residual_weight == pytest.approx(entry["residual_weight"])
        assert (model.batch_size, model.train_freq.frequency) == (entry["batch_size"], entry["train_freq"])
    finally:
        model.get_env().close()
