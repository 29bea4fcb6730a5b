"""
The deepq profile (docs/deepq.md): Baselines deepq's trunk initialization against plain torch, in the SB3 classes and
the fleet; the end-of-run restore of the best checkpoint against deepq's rule written out here, in both; the
profile's settings against the doc's table.
"""

import copy
import inspect
import itertools
import json
import math
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

from sb3_dbrm import DBRM, DSBRM, DoubleDQN, PNormDBRM
from sb3_dbrm.callbacks import RestoreBestCheckpoint
from sb3_dbrm.common.best_checkpoint import BestTrainingReward
from sb3_dbrm.common.deepq import DEEPQ_DQN_HYPERPARAMS, DEEPQ_HYPERPARAMS, DEEPQ_POLICY_KWARGS
from sb3_dbrm.experiments.deepq_profile import LEAVE_ONE_OUT, spec_value
from sb3_dbrm.experiments.profiles import (
    DEEPQ_PROFILES,
    EXPERIMENTS,
    SPEC_FILES,
    experiment_sweeps,
    hyperparameter,
    profile_spec,
)
from sb3_dbrm.experiments.reproduce import main
from sb3_dbrm.experiments.settings import setting_changes
from sb3_dbrm.experiments.spec_checks import ALGORITHMS
from sb3_dbrm.fleet import Fleet
from sb3_dbrm.fleet.fleet import make_member_env

# ---- the trunk's orthogonal initialization -------------------------------------------------------------------------


def torch_trunk(seed: int, obs_dim: int, widths: list[int]) -> list[nn.Linear]:
    """Baselines' mlp trunk in plain torch: Linear layers drawn as nn.Linear draws, then orthogonal of gain √2, zero bias."""
    th.manual_seed(seed)
    sizes = [obs_dim, *widths]
    layers = [nn.Linear(n_in, n_out) for n_in, n_out in itertools.pairwise(sizes)]
    for layer in layers:
        th.nn.init.orthogonal_(layer.weight, gain=math.sqrt(2))
        th.nn.init.zeros_(layer.bias)
    return layers


@pytest.mark.parametrize("algo_class", [DBRM, DoubleDQN, PNormDBRM, DSBRM])
def test_trunk_is_orthogonal_with_gain_sqrt2_as_plain_torch(algo_class):
    model = algo_class("MlpPolicy", "Acrobot-v1", seed=7, policy_kwargs=DEEPQ_POLICY_KWARGS)
    trunk = [module for module in model.q_net.trunk if isinstance(module, nn.Linear)]
    reference = torch_trunk(7, 6, [64, 64])
    for mine, theirs in zip(trunk, reference, strict=True):
        assert th.equal(mine.weight, theirs.weight) and th.equal(mine.bias, theirs.bias)
    first, second = (layer.weight.detach().double() for layer in trunk)
    # (64, 6): orthonormal columns times √2; (64, 64): an orthogonal matrix times √2
    th.testing.assert_close(first.T @ first, 2 * th.eye(6, dtype=th.float64), rtol=0, atol=1e-5)
    th.testing.assert_close(second @ second.T, 2 * th.eye(64, dtype=th.float64), rtol=0, atol=1e-5)
    # the head keeps its glorot-uniform weights: within ±sqrt(6 / (fan_in + fan_out)), not orthogonal
    hidden = model.q_net.action_scores[0]
    assert hidden.weight.abs().max() <= math.sqrt(6 / (64 + 256)) and th.equal(hidden.bias, th.zeros(256))


def test_trunk_init_is_a_switch_of_the_trunk_only():
    plain = DBRM("MlpPolicy", "CartPole-v1", seed=3, policy_kwargs=dict(trunk_init="torch", dueling=True))
    other = DBRM("MlpPolicy", "CartPole-v1", seed=3, policy_kwargs=dict(trunk_init="orthogonal", dueling=True))
    assert not th.equal(plain.q_net.trunk[0].weight, other.q_net.trunk[0].weight)
    with pytest.raises(ValueError, match="`trunk_init` must be one of 'torch', 'orthogonal'"):
        DBRM("MlpPolicy", "CartPole-v1", policy_kwargs=dict(trunk_init="he"))


def test_saved_model_keeps_its_trunk_init(tmp_path):
    model = DBRM("MlpPolicy", "CartPole-v1", seed=1, policy_kwargs=DEEPQ_POLICY_KWARGS)
    model.save(tmp_path / "model.zip")
    loaded = DBRM.load(tmp_path / "model.zip")
    assert loaded.policy.trunk_init == "orthogonal"
    for mine, theirs in zip(model.q_net.parameters(), loaded.q_net.parameters(), strict=True):
        assert th.equal(mine, theirs)


@pytest.mark.parametrize(
    "algo, algo_class, kwargs", [("dbrm", DBRM, DEEPQ_HYPERPARAMS), ("double_dqn", DoubleDQN, DEEPQ_DQN_HYPERPARAMS)]
)
def test_fleet_members_are_the_sb3_class_at_init(algo, algo_class, kwargs):
    seeds = [0, 5]
    fleet = Fleet(algo, "Acrobot-v1", seeds=seeds, device="cpu", **kwargs)
    for k, seed in enumerate(seeds):
        sb3 = algo_class("MlpPolicy", make_member_env("Acrobot-v1"), seed=seed, device="cpu", **kwargs)
        member = fleet.member(k)
        for mine, theirs in zip(member.q_net.parameters(), sb3.q_net.parameters(), strict=True):
            th.testing.assert_close(mine, theirs, rtol=0, atol=0)
        # the fleet's own stacked trunk, against plain torch: weights stored (K, in, out)
        for layer, reference in zip(range(2), torch_trunk(seed, 6, [64, 64]), strict=True):
            assert th.equal(fleet.q_net.weights[layer][k].T, reference.weight)
            assert th.equal(fleet.q_net.biases[layer][k, 0], reference.bias)


# ---- the restore of the best checkpoint -------------------------------------------------------------------------------

CHECK_FREQ, LEARNING_STARTS, STEPS = 200, 100, 1_600  # checks at steps 200, 400, ..., 1 400
# Episodes of one step, whose return is set by the episode's index: episode i >= 100 returns block (i - 100) // 200's
# value (the earlier ones block 0's), so that the 100 episodes before the check at step 200 j are block j - 1's; per seed
BLOCK_RETURNS = {
    # 1.0 saved, 2.0 saved, 2.04 rounds to 2.0 (not saved), 3.0 saved, 1.0, 3.0 (a tie: not saved), 0.5
    0: [1.0, 2.0, 2.04, 3.0, 1.0, 3.0, 0.5],
    # the first check's 5.0 stays the best: 4.96 and 5.04 round to it
    1: [5.0, 1.0, 2.0, 3.0, 4.9, 4.96, 5.04],
}


def episode_return(seed: int, episode: int) -> float:
    blocks = BLOCK_RETURNS[seed]
    return blocks[min(max(episode - 100, 0) // CHECK_FREQ, len(blocks) - 1)]  # the last block's after the last check


class ScheduledRewardEnv(gym.Env):
    """Episodes of one step whose return :func:`episode_return` sets (by the seed of the first reset), whatever the action."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def __init__(self) -> None:
        self.seed, self.episode = 0, -1

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.seed = seed
        self.episode += 1
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), episode_return(self.seed, self.episode), True, False, {}


ENV_ID = "sb3_dbrm_tests/ScheduledReward-v0"
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=ScheduledRewardEnv)


def deepq_saves(seed: int) -> list[int]:
    """The steps at which deepq.learn saves, by its lines 281-326 (baselines/deepq/deepq.py), on this env's rewards."""
    episode_rewards, saved_mean_reward, saves = [0.0], None, []
    for t in range(STEPS):
        rew, done = episode_return(seed, len(episode_rewards) - 1), True
        episode_rewards[-1] += rew
        if done:
            episode_rewards.append(0.0)
        mean_100ep_reward = round(np.mean(episode_rewards[-101:-1]), 1)
        num_episodes = len(episode_rewards)
        if t > LEARNING_STARTS and num_episodes > 100 and t % CHECK_FREQ == 0:  # noqa: SIM102 (deepq's two ifs)
            if saved_mean_reward is None or mean_100ep_reward > saved_mean_reward:
                saves.append(t)
                saved_mean_reward = mean_100ep_reward
    return saves


def test_the_reference_saves_where_the_schedule_says():
    assert deepq_saves(0) == [200, 400, 800] and deepq_saves(1) == [200]


def test_rule_checks_only_at_its_steps_with_enough_episodes():
    rule = BestTrainingReward(check_freq=10, learning_starts=10, n_episodes=2)
    rule.add_episode(1.0)
    assert not rule.due(20)  # one episode of the two the mean needs
    rule.add_episode(2.0)
    assert not rule.due(10) and not rule.due(25) and rule.due(20)
    assert rule.check(20) and rule.best == 1.5
    rule.add_episode(1.04)  # mean 1.52, rounded 1.5: no better
    assert not rule.check(30) and rule.best == 1.5


class WeightsAfterUpdates(BaseCallback):
    """The policy's state after the updates of each step t (read at step t + 1, before its own update), and the last."""

    def __init__(self) -> None:
        super().__init__()
        self.after: dict[int, dict] = {}

    def _on_step(self) -> bool:
        self.after[self.num_timesteps - 2] = copy.deepcopy(self.model.policy.state_dict())
        return True

    def _on_training_end(self) -> None:
        self.after["last"] = copy.deepcopy(self.model.policy.state_dict())


def assert_same_state(mine: dict, theirs: dict, same: bool = True) -> None:
    equal = all(th.equal(mine[key], theirs[key]) for key in theirs)
    assert equal == same


@pytest.mark.parametrize("algo_class", [DBRM, DoubleDQN])
@pytest.mark.parametrize("seed", [0, 1])
def test_sb3_restores_the_policy_of_the_best_check(algo_class, seed):
    model = algo_class(
        "MlpPolicy",
        ENV_ID,
        seed=seed,
        learning_starts=LEARNING_STARTS,
        train_freq=1,
        policy_kwargs=dict(net_arch=[16]),
        learning_rate=1e-2,
        **({"target_update_interval": 500} if algo_class is DoubleDQN else {}),
    )
    spy, restore = WeightsAfterUpdates(), RestoreBestCheckpoint(CHECK_FREQ)
    model.learn(STEPS, callback=[spy, restore])  # the spy first: it sees the last policy before the restore
    best = deepq_saves(seed)[-1]
    assert restore.best_step == best and restore.rule.best == BLOCK_RETURNS[seed][best // CHECK_FREQ - 1]
    state = model.policy.state_dict()
    assert_same_state(state, spy.after[best])
    assert_same_state(state, spy.after["last"], same=False)  # it learned after the best check
    assert_same_state(spy.after[best], spy.after[best - 1], same=False)  # the saved policy has step best's update


@pytest.mark.parametrize("algo", ["dbrm", "double_dqn"])
def test_fleet_restores_each_members_best_check(algo):
    seeds = [0, 1]
    fleet = Fleet(
        algo,
        ENV_ID,
        seeds=seeds,
        device="cpu",
        best_checkpoint_freq=CHECK_FREQ,
        learning_starts=LEARNING_STARTS,
        learning_rate=1e-2,
        policy_kwargs=dict(net_arch=[16]),
    )
    after: dict[int, th.Tensor] = {}

    def record(step, *transitions):  # called before step's update: the weights after step - 1's
        after[step - 1] = fleet.q_net.flat().clone()

    fleet.learn(STEPS, recorder=record)
    best = [deepq_saves(seed)[-1] for seed in seeds]
    assert list(fleet.best_checkpoints.saved_steps) == best
    restored = fleet.q_net.flat()
    for k, step in enumerate(best):
        assert th.equal(restored[k], after[step][k])
        assert not th.equal(restored[k], after[STEPS - 2][k])


class Interrupted(Exception):
    pass


def test_a_resumed_fleet_restores_what_an_uninterrupted_one_does(tmp_path):
    def make() -> Fleet:
        kwargs = dict(learning_starts=LEARNING_STARTS, learning_rate=1e-2, policy_kwargs=dict(net_arch=[16]))
        return Fleet("dbrm", ENV_ID, seeds=[0, 1], device="cpu", best_checkpoint_freq=CHECK_FREQ, **kwargs)

    straight = make().learn(STEPS)

    def stop(step, *transitions):
        if step == 1_000:  # after the checkpoint of step 800: seed 1 saved (at 200), seed 0's best (800) still ahead
            raise Interrupted

    with pytest.raises(Interrupted):
        make().learn(STEPS, checkpoint_dir=tmp_path, checkpoint_interval=400, recorder=stop)
    resumed = make().learn(STEPS, checkpoint_dir=tmp_path, checkpoint_interval=400)
    assert list(resumed.best_checkpoints.saved_steps) == list(straight.best_checkpoints.saved_steps) == [800, 200]
    assert th.equal(resumed.q_net.flat(), straight.q_net.flat())
    with pytest.raises(ValueError, match="checkpoint of another fleet"):  # the restore is part of what defines a fleet
        Fleet("dbrm", ENV_ID, seeds=[0, 1], device="cpu", learning_starts=LEARNING_STARTS).learn(
            STEPS, checkpoint_dir=tmp_path
        )


# ---- the profile against the doc's table (docs/deepq.md) ---------------------------------------------------------

DOC = Path(__file__).parents[1] / "docs" / "deepq.md"
Q_LEARNING, DBRM_ARMS = {"double_dqn"}, {"dbrm", "pnorm_dbrm", "dsbrm"}
RUN_KEYS = ("n_evals", "eval_episodes", "eval_epsilon", "eval_max_episode_steps")  # RunConfig's, not the algorithm's


def doc_settings() -> list[tuple[str, str, Any]]:
    """The table's rows: (setting, arms, each `key: value` of its profile column), the values parsed as YAML."""
    lines = DOC.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| setting | deepq default |"))
    rows = []
    for line in itertools.takewhile(lambda line: line.startswith("|"), lines[start + 2 :]):
        setting, _, _, _, profile, arms = (cell.strip() for cell in line.strip().strip("|").split("|"))
        for key, value in re.findall(r"`([A-Za-z_.]+): ([^`]+)`", profile):
            rows.append((setting, arms, key, yaml.safe_load(value)))
    return rows


def subjects() -> list[tuple[str, str, Any]]:
    """Every run and dataset collector of the deepq profile: (sweep, kind, config)."""
    names = dict.fromkeys(name for experiment in EXPERIMENTS for name in experiment_sweeps(experiment))
    found = []
    for name in names:
        spec = profile_spec(name, "deepq")
        found += [(name, "run", run) for run in spec.runs] + [(name, "collector", dataset) for dataset in spec.datasets]
    return found


def resolved(kind: str, config: Any, key: str) -> Any:
    """What a run (or a collector) is built with for a key of the table; ``KeyError`` where it does not apply."""
    if key == "algorithm":
        return ALGORITHMS[config.algo].__name__
    if key == "best_checkpoint_freq":
        return config.best_checkpoint_freq
    if key in RUN_KEYS:
        if kind != "run":
            raise KeyError(key)
        return getattr(config, key)
    top, *path = key.split(".")
    if top not in inspect.signature(ALGORITHMS[config.algo]).parameters:
        raise KeyError(key)  # e.g. `loss`, which PNormDBRM and DSBRM do not take
    value = hyperparameter(config, top)
    for part in path:
        value = value[part]
    return spec_value(value)


def applies(arms: str, kind: str, config: Any) -> bool:
    if arms == "Q-learning":
        return config.algo in Q_LEARNING
    if arms == "DBRM":
        return config.algo in DBRM_ARMS
    if arms == "online":
        return kind == "collector" or config.mode == "online"
    assert arms == "all", arms
    return True


def test_the_docs_table_is_what_the_deepq_profile_runs():
    rows = doc_settings()
    assert {key for *_, key, _ in rows} >= {
        "policy_kwargs.trunk_init",
        "policy_kwargs.dueling",
        "algorithm",
        "max_grad_norm",
        "replay_buffer_kwargs.handle_timeout_termination",
        "best_checkpoint_freq",
        "exploration_initial_eps",
        "gamma",
    }
    everything = subjects()
    assert {sweep for sweep, _, _ in everything} == set(SPEC_FILES)
    for setting, arms, key, value in rows:
        checked = 0
        for sweep, kind, config in everything:
            # the factor sweeps that take one of deepq's settings away (docs/deepq.md): not that one
            if not applies(arms, kind, config) or key.split(".")[0] in LEAVE_ONE_OUT.get(sweep, {}):
                continue
            try:
                actual = resolved(kind, config, key)
            except KeyError:
                continue
            assert actual == value, (setting, key, sweep, kind, getattr(config, "run_id", None))
            checked += 1
        assert checked, (setting, key)  # no row of the table is about nothing


def test_each_factor_sweep_changes_one_thing_from_the_deepq_settings():
    onpolicy = profile_spec("onpolicy", "deepq")
    schedule = {"exploration_fraction": [("0.1", "1")], "exploration_initial_eps": [("1", "0.1")]}
    no_head = {
        "policy_kwargs.dueling": [("true", "false")],
        "policy_kwargs.head_net_arch": [("[256]", "[]")],
        "policy_kwargs.head_init": [("glorot", "torch")],
    }
    arms = ("double_dqn", "dbrm")
    expected = {
        "factors": {"dbrm": {"residual_weight": [("1", "0"), ("1", "0.25"), ("1", "0.5"), ("1", "0.75")]}},
        "timeouts": {"dbrm": {"replay_buffer_kwargs.handle_timeout_termination": [("false", "true")]}},
        "time_limit": {algo: {"max_episode_steps": [("500", "1000"), ("200", "1000")]} for algo in arms},
        "exploration": {algo: schedule for algo in arms},
        "deepq_head": {algo: no_head for algo in arms},
    }
    for name, changes in expected.items():
        assert setting_changes(onpolicy, profile_spec(name, "deepq")) == changes, name


def test_deepq_profiles_have_the_thesis_profiles_runs():
    # the same experiments, seeds, envs and run lengths; the Q-learning arm renamed
    for name in SPEC_FILES:
        for deepq, sizes in DEEPQ_PROFILES.items():
            ours, theirs = profile_spec(name, deepq), profile_spec(name, sizes)
            renamed = {
                run.run_id.replace("dqn_", "double_dqn_", 1) if run.algo == "dqn" else run.run_id for run in theirs.runs
            }
            assert {run.run_id for run in ours.runs} == renamed, (name, deepq)
            assert {(run.env_id, run.seed, run.n_timesteps) for run in ours.runs} == {
                (run.env_id, run.seed, run.n_timesteps) for run in theirs.runs
            }


# ---- end to end --------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_deepq_smoke_profile_end_to_end(tmp_path):
    # the smoke profile's sizes with deepq's settings: sweeps, datasets, the drift analysis, figures, REPORT.md
    assert main(["drift", "--profile", "deepq_smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "--profile deepq_smoke" in report and "Settings: OpenAI Baselines `deepq.learn`'s" in report
    assert "residual drift" in report and "Double DQN" in report
    results = pd.read_csv(tmp_path / "results.csv")
    assert set(results["sweep"]) == {"onpolicy", "offline"} and set(results["algo"]) == {"double_dqn", "dbrm"}
    runs = tmp_path / "runs"
    configs = [json.loads(path.read_text()) for path in runs.glob("*/*/config.json")]
    online = [config for config in configs if config.get("mode") == "online"]
    assert online and all(config["best_checkpoint_freq"] == 10_000 for config in online)
    assert all(config["hyperparams"]["policy_kwargs"]["trunk_init"] == "orthogonal" for config in online)
    datasets = [config for config in configs if "policy" in config]  # the collectors'
    assert datasets and all((config["algo"], config["best_checkpoint_freq"]) == ("double_dqn", 10_000) for config in datasets)
    markers = [json.loads(path.read_text()) for path in runs.glob("*/*/done.json")]
    assert markers and all(marker.get("engine") == "fleet" for marker in markers)  # the default engine
    model = DoubleDQN.load(next((runs / "onpolicy").glob("double_dqn_*/model.zip")))
    assert model.policy.dueling and model.policy.trunk_init == "orthogonal"
    assert not model.replay_buffer_kwargs.get("handle_timeout_termination", True)
