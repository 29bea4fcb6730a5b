"""Datasets collected on the fleet: collect_dataset's semantics, member by member, resumable; the sweep's fleet datasets."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_dbrm.experiments import parse_spec, run_sweep, run_sweeps
from sb3_dbrm.experiments.fleet_datasets import fleet_collects, fleet_source, group_datasets, learned_source
from sb3_dbrm.experiments.fleet_runs import FLEETS_FOLDER
from sb3_dbrm.experiments.runs import dataset_folder, execute_dataset, run_folder
from sb3_dbrm.fleet import Fleet, collect_datasets
from sb3_dbrm.fleet.collect import _Records
from sb3_dbrm.offline import TransitionDataset, collect_dataset

ARRAYS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated")


def assert_episodes_unbroken(dataset: TransitionDataset) -> None:
    """Each transition's s' is the next one's s, except where an episode ended (the next is a reset)."""
    ended = dataset.terminated | dataset.truncated
    follows = np.all(dataset.next_observations[:-1] == dataset.observations[1:], axis=1)
    np.testing.assert_array_equal(follows[~ended[:-1]], True)
    assert not follows[ended[:-1]].any(), "an episode's last s' is never the next episode's first s"


def test_learning_collection_records_each_members_replay_buffer() -> None:
    fleet = Fleet("dqn", "CartPole-v1", seeds=[0, 1], device="cpu", learning_starts=1_000)
    datasets = collect_datasets(fleet, 2_000, learn=True, metadata=[{"name": "a"}, {"name": "b"}])
    assert fleet.n_updates == 1_000
    for k, dataset in enumerate(datasets):
        assert len(dataset) == 2_000
        replay = fleet.member(k).replay_buffer
        assert replay.pos == 2_000 and not replay.full  # every transition is in the buffer, in order
        np.testing.assert_array_equal(dataset.observations, replay.observations[:2_000, 0])
        np.testing.assert_array_equal(dataset.next_observations, replay.next_observations[:2_000, 0])
        np.testing.assert_array_equal(dataset.actions, replay.actions[:2_000, 0, 0])
        np.testing.assert_array_equal(dataset.rewards, replay.rewards[:2_000, 0])
        # the fleet stores a truncation as not terminal (handle_timeout_termination): its dones are terminations
        np.testing.assert_array_equal(dataset.terminated, replay.dones[:2_000, 0] == 1)
        assert_episodes_unbroken(dataset)
        # CartPole terminates exactly when s' leaves the bounds (|x| > 2.4, |theta| > 12 degrees)
        out = (np.abs(dataset.next_observations[:, 0]) > 2.4) | (np.abs(dataset.next_observations[:, 2]) > 12 * np.pi / 180)
        np.testing.assert_array_equal(dataset.terminated, out)
        assert dataset.metadata["n_episodes"] == int(dataset.terminated.sum() + dataset.truncated.sum()) > 10
        assert dataset.metadata["seed"] == k and dataset.metadata["name"] == "ab"[k]
        assert dataset.metadata["engine"] == "fleet" and dataset.metadata["learn"] is True
    assert not np.array_equal(datasets[0].actions, datasets[1].actions)


def test_truncations_at_the_time_limit_as_sb3_records_them() -> None:
    # MountainCar under random actions (learning never starts) ends every episode at its 200-step limit
    settings = dict(learning_starts=10_000, exploration_fraction=1.0, exploration_initial_eps=1.0, exploration_final_eps=1.0)
    fleet = Fleet("dqn", "MountainCar-v0", seeds=[0, 1], device="cpu", **settings)
    datasets = collect_datasets(fleet, 1_000, learn=True)
    from stable_baselines3 import DQN

    sb3 = collect_dataset(DQN("MlpPolicy", "MountainCar-v0", seed=0, **settings), 1_000, learn=True, seed=0)
    ends = np.arange(1_000) % 200 == 199
    for dataset in [*datasets, sb3]:
        np.testing.assert_array_equal(dataset.truncated, ends)
        assert not dataset.terminated.any()
        assert dataset.metadata["n_episodes"] == 5
        assert_episodes_unbroken(dataset)
    assert sorted(datasets[0].metadata) == sorted([*sb3.metadata, "engine"])
    assert datasets[0].metadata["exploration"] == sb3.metadata["exploration"]


def test_a_termination_at_the_time_limit_is_a_termination() -> None:
    space = spaces.Box(-1, 1, (2,), np.float32)
    records = _Records(2, 1, space, None, {})
    records.add(
        0, np.zeros((2, 2)), np.array([0, 1]), np.zeros(2), np.ones((2, 2)), np.array([True, False]), np.array([True, True])
    )
    assert records.arrays["terminated"][:, 0].tolist() == [True, False]
    assert records.arrays["truncated"][:, 0].tolist() == [False, True]


@pytest.fixture(scope="module")
def trained() -> Fleet:
    fleet = Fleet("dqn", "CartPole-v1", seeds=[3, 4], device="cpu", learning_starts=200)
    fleet.learn(1_500)
    return fleet


def test_trained_collection_with_random_action_prob_one_acts_uniformly(trained: Fleet) -> None:
    for k, dataset in enumerate(collect_datasets(trained, 2_000, random_action_prob=1.0)):
        rng = np.random.default_rng(trained.seeds[k])
        expected = []
        for _ in range(2_000):
            assert rng.random() < 1.0
            expected.append(rng.integers(0, 2))
        np.testing.assert_array_equal(dataset.actions, expected)
        assert abs(dataset.actions.mean() - 0.5) < 0.05
        assert dataset.metadata["random_action_prob"] == 1.0 and dataset.metadata["learn"] is False


def test_trained_collection_with_random_action_prob_zero_is_greedy(trained: Fleet) -> None:
    datasets = collect_datasets(trained, 1_000, random_action_prob=0.0)
    for k, dataset in enumerate(datasets):
        greedy, _ = trained.member(k).predict(dataset.observations, deterministic=True)
        np.testing.assert_array_equal(dataset.actions, greedy)
        assert 0 < dataset.actions.mean() < 1
        assert_episodes_unbroken(dataset)
    assert not np.array_equal(datasets[0].observations, datasets[1].observations)


def test_trained_collection_equals_collect_dataset_on_each_member() -> None:
    fleet = Fleet("dqn", "CartPole-v1", seeds=[5, 6], device="cpu", noise_level=0.2, learning_starts=200)
    fleet.learn(1_000)
    datasets = collect_datasets(fleet, 800, random_action_prob=0.6)
    for k, dataset in enumerate(datasets):
        sb3 = collect_dataset(fleet.member(k), 800, random_action_prob=0.6, seed=fleet.seeds[k])
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(dataset, name), getattr(sb3, name), err_msg=name)
        assert dataset.metadata == {**sb3.metadata, "engine": "fleet"}


RESUME_SCRIPT = """
import sys, numpy as np, torch as th
th.set_num_threads(1)
from sb3_dbrm.fleet import Fleet, collect_datasets
folder, out = sys.argv[1:]
def fleet():
    return Fleet("dqn", "sb3_dbrm/NoisyCartPole-v1", seeds=[0, 1], vary={"noise_level": [0.1]}, device="cpu",
                 learning_starts=1_000)
learning = collect_datasets(fleet(), 1_500, learn=True, checkpoint_dir=f"{folder}/learning", checkpoint_interval=300)
trained = fleet().learn(600, checkpoint_dir=f"{folder}/trained", checkpoint_interval=300)
acting = collect_datasets(trained, 10_000, random_action_prob=0.5, checkpoint_dir=f"{folder}/trained",
                          checkpoint_interval=1_000)
arrays = {f"{name}{k}": getattr(dataset, name) for k, dataset in enumerate([*learning, *acting])
          for name in ("observations", "actions", "rewards", "next_observations", "terminated", "truncated")}
np.savez(out, params=trained.q_net.flat().numpy(), **arrays)
"""


def test_killed_collection_resumes_to_the_same_datasets(tmp_path: Path) -> None:
    script = tmp_path / "collect.py"
    script.write_text(RESUME_SCRIPT)
    command = [sys.executable, str(script)]
    subprocess.run([*command, str(tmp_path / "straight"), str(tmp_path / "straight.npz")], check=True)
    # the same collections started again with the same command after SIGKILLs: once while the fleet learns and
    # records (after its first checkpoint), once while the trained policies act (after their first checkpoint)
    resumed = [*command, str(tmp_path / "killed"), str(tmp_path / "resumed.npz")]
    for checkpoint, total in (("learning/fleet_checkpoint.pt", 1_500), ("trained/acting_checkpoint.pt", 10_000)):
        process = subprocess.Popen(resumed)
        path = tmp_path / "killed" / checkpoint
        deadline = time.time() + 120
        while not path.exists() and process.poll() is None and time.time() < deadline:
            time.sleep(0.005)
        assert process.poll() is None, "the collection ended before it could be killed"
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        state = th.load(path, weights_only=False)
        assert 0 < state.get("num_timesteps", state.get("step")) < total, "killed after a checkpoint, before the end"
    assert not (tmp_path / "resumed.npz").exists()
    subprocess.run(resumed, check=True)
    straight, again = np.load(tmp_path / "straight.npz"), np.load(tmp_path / "resumed.npz")
    assert sorted(straight.files) == sorted(again.files) and len(straight.files) == 1 + 4 * 6
    for key in straight.files:
        np.testing.assert_array_equal(straight[key], again[key], err_msg=key)


TINY = dict(learning_starts=50, buffer_size=1_000, target_update_interval=50)


def offline_spec(name: str, dataset: dict) -> dict:
    return {
        "name": name,
        "mode": "offline",
        "n_timesteps": 100,
        "n_evals": 2,
        "eval_episodes": 2,
        "grid": {"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]},
        "hyperparams": {"dbrm": {"learning_starts": 50, "buffer_size": 1_000}},
        "dataset": {"algo": "dqn", "n_steps": 300, "hyperparams": TINY, **dataset},
    }


@pytest.mark.parametrize(
    "dataset", [{"policy": "learning"}, {"policy": "trained", "train_timesteps": 200, "random_action_prob": 0.6}]
)
def test_offline_sweep_collects_its_datasets_as_one_fleet(dataset: dict, tmp_path: Path) -> None:
    spec = parse_spec(offline_spec("off", dataset))
    (group,) = group_datasets(spec.datasets, spec.name)
    assert [d.seed for d in group.datasets] == [0, 1]
    report = run_sweep(spec, tmp_path / "fleet", progress=False, engine="fleet")
    assert sorted((o.kind, o.status) for o in report.outcomes) == [("dataset", "done")] * 2 + [("run", "done")] * 2
    # the same dataset collected by SB3, as the SB3 engine does
    sb3_root = str(tmp_path / "sb3")
    assert execute_dataset(spec.datasets[0], sb3_root).status == "done"
    sb3_folder = dataset_folder(sb3_root, spec.datasets[0])
    sb3 = TransitionDataset.load(sb3_folder / "dataset.npz")
    sb3_done = json.loads((sb3_folder / "done.json").read_text())
    for config in spec.datasets:
        folder = dataset_folder(tmp_path / "fleet", config)
        assert {path.name for path in sb3_folder.iterdir()} <= {path.name for path in folder.iterdir()}
        assert json.loads((folder / "config.json").read_text()) == json.loads(json.dumps(config.to_dict()))
        done = json.loads((folder / "done.json").read_text())
        assert done["engine"] == "fleet" and set(sb3_done) <= set(done)
        assert done["summary"]["n_steps"] == 300 and set(done["summary"]) == set(sb3_done["summary"])
        loaded = TransitionDataset.load(folder / "dataset.npz")
        assert len(loaded) == 300 and loaded.metadata["engine"] == "fleet"
        assert sorted(loaded.metadata) == sorted([*sb3.metadata, "engine"])
        assert loaded.metadata["dataset_config"] == sb3.metadata["dataset_config"] | {"seed": config.seed}
        assert loaded.metadata["seed"] == config.seed
        from stable_baselines3 import DQN

        assert DQN.load(folder / "model.zip").num_timesteps == (300 if dataset["policy"] == "learning" else 200)
    # the checkpoint (records included) is deleted once the datasets are done
    assert not list((tmp_path / "fleet" / "off" / FLEETS_FOLDER).iterdir())


def test_datasets_the_fleet_cannot_collect_are_collected_by_sb3(tmp_path: Path) -> None:
    spec = parse_spec(offline_spec("off", {"policy": "learning", "hyperparams": {**TINY, "n_steps": 3}}))
    assert not any(fleet_collects(dataset) for dataset in spec.datasets)
    report = run_sweep(spec, tmp_path, progress=False, engine="fleet")
    assert sorted((o.kind, o.status) for o in report.outcomes) == [("dataset", "done")] * 2 + [("run", "done")] * 2
    for dataset in spec.datasets:
        assert "engine" not in json.loads((dataset_folder(tmp_path, dataset) / "done.json").read_text())
        assert "engine" not in TransitionDataset.load(dataset_folder(tmp_path, dataset) / "dataset.npz").metadata


def test_a_dsbrm_collector_goes_to_a_fleet_only_on_an_env_with_second_samples() -> None:
    from dataclasses import replace

    spec = parse_spec(offline_spec("off", {"policy": "learning", "hyperparams": TINY}))
    dataset = spec.datasets[0]
    assert fleet_collects(replace(dataset, algo="dsbrm", env_id="CartPole-v1"))
    # CartPole-v0 has no batched fleet env, so no sample_next to draw DSBRM's second samples: SB3 collects it
    assert not fleet_collects(replace(dataset, algo="dsbrm", env_id="CartPole-v0"))
    assert fleet_collects(replace(dataset, algo="dbrm", env_id="CartPole-v0"))


def test_a_trained_collector_starts_from_the_collector_of_the_same_learning(tmp_path: Path) -> None:
    from stable_baselines3 import DQN

    trained = parse_spec(offline_spec("act", {"policy": "trained", "train_timesteps": 200, "random_action_prob": 0.6}))
    learning = parse_spec(offline_spec("learn", {"policy": "learning", "n_steps": 200}))
    assert [learned_source(dataset) for dataset in trained.datasets] == learning.datasets
    # straight: the fleet learns its collectors, then they act
    straight = tmp_path / "straight"
    run_sweep(trained, straight, progress=False, engine="fleet")
    # shared: the learning datasets first; the trained fleet then starts from their collectors
    shared = tmp_path / "shared"
    run_sweep(learning, shared, progress=False, engine="fleet")
    assert all(fleet_source(dataset, shared) is not None for dataset in trained.datasets)
    assert fleet_source(trained.datasets[0], straight) is None
    run_sweep(trained, shared, progress=False, engine="fleet")
    # together: the trained sweep first, on one pool of two workers; its collection waits for the learning one's
    together = tmp_path / "together"
    reports = run_sweeps([trained, learning], together, workers=2, progress=False, engine="fleet")
    assert [report.results_path.parent.name for report in reports] == ["act", "learn"]
    assert all(outcome.status == "done" for report in reports for outcome in report.outcomes)
    for config in trained.datasets:
        shared_data, together_data = (
            TransitionDataset.load(dataset_folder(root, config) / "dataset.npz") for root in (shared, together)
        )
        for key in ARRAYS:
            np.testing.assert_array_equal(getattr(shared_data, key), getattr(together_data, key), err_msg=key)
        assert "collector_from" in json.loads((dataset_folder(together, config) / "done.json").read_text())
    for config, source in zip(trained.datasets, learning.datasets, strict=True):
        folders = [dataset_folder(root, config) for root in (straight, shared)]
        first, second = (TransitionDataset.load(folder / "dataset.npz") for folder in folders)
        for key in ARRAYS:
            np.testing.assert_array_equal(getattr(first, key), getattr(second, key), err_msg=key)
        markers = [json.loads((folder / "done.json").read_text()) for folder in folders]
        assert "collector_from" not in markers[0] and markers[1]["collector_from"] == source.dataset_id
        models = [DQN.load(folder / "model.zip") for folder in folders]
        assert models[0].num_timesteps == models[1].num_timesteps == 200
        for a, b in zip(models[0].q_net.parameters(), models[1].q_net.parameters(), strict=True):
            assert th.equal(a, b)
        assert (folders[1] / "tb").is_dir()
    # the runs on them agree too
    for run in trained.runs:
        evaluations = [np.load(run_folder(root, run) / "evaluations.npz")["results"] for root in (straight, shared)]
        np.testing.assert_array_equal(*evaluations)


def test_the_thesis_exploration_buffers_start_from_the_off_policy_collectors() -> None:
    from sb3_dbrm.experiments.profiles import profile_spec

    for profile in ("thesis", "quick"):
        offline = {dataset.dataset_id for dataset in profile_spec("offline", profile).datasets}
        sources = [learned_source(dataset) for dataset in profile_spec("pnorm", profile).datasets]
        assert sources and all(source is not None and source.dataset_id in offline for source in sources)
        assert all(fleet_collects(source) for source in sources if source is not None)
