import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from sb3_dbrm import DBRM
from sb3_dbrm.experiments import SpecError, load_spec, parse_spec, run_sweep
from sb3_dbrm.experiments.runs import make_env
from sb3_dbrm.experiments.storage import task_lock
from sb3_dbrm.experiments.sweep import main

SPECS = Path(__file__).parent.parent / "sb3_dbrm" / "experiments" / "specs"
TINY = dict(learning_starts=50, buffer_size=1_000)


def tiny_spec(**changes) -> dict:
    spec = {
        "name": "tiny",
        "n_timesteps": 150,
        "n_evals": 3,
        "eval_episodes": 3,
        "grid": {"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "seed": [0]},
        "hyperparams": {"dqn": {**TINY, "target_update_interval": 50, "train_freq": 1}, "dbrm": TINY},
    }
    spec.update(changes)
    return spec


def write_spec(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec))
    return path


def done_runs(out: Path, name: str = "tiny") -> dict[str, dict]:
    return {
        run.name: json.loads((run / "done.json").read_text())
        for run in (out / name).glob("*/")
        if (run / "done.json").exists()
    }


BAD_SPECS = [
    (
        {"grid": {"algo": ["dqn", "ppo"], "env": ["CartPole-v1"]}},
        "grid.algo: unknown algorithm 'ppo'; allowed values: dqn, dbrm",
    ),
    (
        {"grid": {"algo": ["dqn"], "env": ["CartPol-v1"]}},
        "grid.env: unknown environment 'CartPol-v1' (did you mean CartPole-v1",
    ),
    ({"grid": {"algo": ["dqn"], "env": ["Pendulum-v1"]}}, "need Discrete actions"),
    ({"grid": {"algo": ["dqn"], "env": ["CartPole-v1"], "seed": []}}, "grid.seed: empty list"),
    ({"grid": {"algo": ["dqn"], "env": ["CartPole-v1"], "seed": ["one"]}}, "grid.seed: expected non-negative integers"),
    ({"grid": {"algo": ["dbrm"], "env": ["CartPole-v1"], "p": [6]}}, "grid.p: not a hyperparameter of dbrm"),
    ({"n_timesteps": "100"}, "n_timesteps: expected an integer >= 1, got '100'"),
    ({"n_evals": 1}, "n_evals: expected an integer >= 2"),
    ({"eval_episodes": 2.5}, "eval_episodes: expected an integer >= 1"),
    ({"mode": "batch"}, "mode: unknown mode 'batch'; allowed values: online, offline"),
    ({"mode": "offline"}, "dataset: missing"),
    ({"dataset": {"n_steps": 10}}, "dataset: only for mode: offline"),
    ({"hyperparams": {"dqn": {"learning_rate": "fast"}}}, "hyperparams.dqn.learning_rate: expected"),
    ({"hyperparams": {"dqn": {"lr": 0.1}}}, "hyperparams.dqn: unknown hyperparameter 'lr' for dqn; allowed keys: policy,"),
    ({"hyperparams": {"dbrm": {"policy_kwargs": {"activation_fn": "swish"}}}}, "activation_fn: unknown activation 'swish'"),
    ({"hyperparams": {"a2c": {}}}, "hyperparams: unknown algorithm 'a2c'"),
    ({"epochs": 3}, "spec: unknown key 'epochs'; allowed keys: name, mode, n_timesteps"),
    ({"name": False}, "YAML reads a bare on/off/yes/no as a boolean"),
    ({"hyperparams": {"dbrm": {"gamma": 2}}}, "hyperparams.dbrm: `gamma` must be a number in [0, 1] (got 2)"),
    ({"hyperparams": {"dqn": {"buffer_size": -5}}}, "hyperparams.dqn: `buffer_size` must be an integer >= 1 (got -5)"),
    ({"hyperparams": {"dqn": {"max_grad_norm": -1}}}, "hyperparams.dqn: `max_grad_norm` must be a number > 0 (got -1)"),
    ({"hyperparams": {"dbrm": {"batch_size": 0}}}, "hyperparams.dbrm: `batch_size` must be an integer >= 1 (got 0)"),
    ({"hyperparams": {"dbrm": {"tau": 0.5}}}, "hyperparams.dbrm: DBRM has no target network: `tau` must be None"),
    (
        {"grid": {"algo": ["dbrm"], "env": ["CartPole-v1"], "residual_weight": [1.5]}},
        "grid.residual_weight: `residual_weight`",
    ),
    ({"grid": {"algo": [["dqn"]], "env": ["CartPole-v1"]}}, "grid.algo: unknown algorithm ['dqn']; allowed values:"),
    ({"n_timesteps": {"CartPole-v1": 100, "Acrobot-v1": 100}}, "n_timesteps: 'Acrobot-v1' is not an env of the grid"),
]


@pytest.mark.parametrize("changes, message", BAD_SPECS)
def test_bad_spec_fails_before_anything_runs(changes, message, tmp_path, capsys):
    spec = write_spec(tmp_path / "spec.yml", tiny_spec(**changes))
    assert main([str(spec), "--out", str(tmp_path / "out"), "--workers", "1"]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--out", "FILE"], "argument --out: FILE is a file, not a folder"),
        (["--workers", "0"], "argument --workers: expected an integer >= 1, got 0"),
        (["--address", "auto"], "--address is for --executor ray"),
    ],
)
def test_bad_arguments_are_usage_errors_and_write_nothing(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    spec = write_spec(tmp_path / "spec.yml", tiny_spec())
    (tmp_path / "FILE").write_text("mine")
    with pytest.raises(SystemExit) as exit_info:
        main([str(spec), *args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert sorted(path.name for path in tmp_path.iterdir()) == ["FILE", "spec.yml"]


def test_offline_dataset_settings_are_checked():
    with pytest.raises(SpecError, match=r"dataset\.policy: unknown policy 'greedy'; allowed values: learning, trained"):
        parse_spec(tiny_spec(mode="offline", dataset={"n_steps": 10, "policy": "greedy"}))
    with pytest.raises(SpecError, match="policy: trained needs train_timesteps"):
        parse_spec(tiny_spec(mode="offline", dataset={"n_steps": 10, "policy": "trained", "random_action_prob": 0.6}))


@pytest.mark.parametrize("path", sorted(SPECS.glob("*.yml")), ids=lambda path: path.stem)
def test_example_specs_parse(path):
    spec = load_spec(path)
    assert spec.runs and spec.name == path.stem


def test_grid_expansion():
    spec = parse_spec(
        tiny_spec(
            grid={"algo": ["pnorm_dbrm"], "env": ["CartPole-v1", "Acrobot-v1"], "seed": [0, 1], "p": [6, 10]},
            n_timesteps={"CartPole-v1": 100, "Acrobot-v1": 200},
            hyperparams={"pnorm_dbrm": {"learning_starts": 10}},
        )
    )
    assert len(spec.runs) == 8
    run = spec.runs[-1]
    assert (run.env_id, run.seed, run.hyperparams, run.n_timesteps) == ("Acrobot-v1", 1, {"learning_starts": 10, "p": 10}, 200)
    assert run.run_id == "pnorm_dbrm_Acrobot-v1_noise0.0_seed1_p10"


def test_online_sweep_writes_tidy_results_and_never_redoes_a_run(tmp_path):
    spec = parse_spec(tiny_spec())
    report = run_sweep(spec, tmp_path, progress=False)
    assert [outcome.status for outcome in report.outcomes] == ["done", "done"]
    results = pd.read_csv(report.results_path)
    assert len(results) == 2 * 3
    expected = ["algo", "env", "noise_level", "seed", "timestep", "mc_return", "ci_low", "ci_high", "loss", "bellman_residual"]
    assert set(expected) <= set(results.columns)
    assert results.groupby("algo")["timestep"].apply(list).to_dict() == {"dbrm": [0, 75, 150], "dqn": [0, 75, 150]}
    # DQN's residual through BellmanResidualCallback; the first evaluation comes before any training
    last = results[results["timestep"] == 150]
    assert last["loss"].notna().all() and last["bellman_residual"].notna().all()
    assert results.loc[results["timestep"] == 0, "loss"].isna().all()
    # CartPole episodes of an untrained agent end by termination within ~40 steps: counted up to each evaluation
    for _, run in results.groupby("run_id"):
        counts = run.sort_values("timestep")["terminations"].to_list()
        assert counts[0] == 0 and 0 < counts[1] < counts[2] <= 150 // 8
    # the final model's diagnostics, in the last row only
    assert last[["q0", "mc0", "action_gap"]].notna().all().all() and (last["action_gap"] >= 0).all()
    assert results.loc[results["timestep"] < 150, ["q0", "mc0", "action_gap"]].isna().all().all()
    run_dir = tmp_path / "tiny" / "dbrm_CartPole-v1_noise0.0_seed0"
    assert DBRM.load(run_dir / "model.zip").num_timesteps == 150
    assert list((run_dir / "tb").iterdir())

    before = done_runs(tmp_path)
    again = run_sweep(spec, tmp_path, progress=False)
    assert again.outcomes == [] and again.n_skipped == 2
    assert done_runs(tmp_path) == before
    # a finished run made with other settings is not silently reused
    changed = tiny_spec(hyperparams={"dqn": {**TINY, "target_update_interval": 60, "train_freq": 1}, "dbrm": TINY})
    with pytest.raises(SpecError, match="another configuration"):
        run_sweep(parse_spec(changed), tmp_path, progress=False)


def test_offline_sweep_collects_each_dataset_once(tmp_path):
    spec = tiny_spec(
        name="off",
        mode="offline",
        n_timesteps=60,
        grid={"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "seed": [0]},
        dataset={"n_steps": 200, "hyperparams": TINY},
    )
    report = run_sweep(parse_spec(spec), tmp_path, progress=False)
    assert sorted((outcome.kind, outcome.status) for outcome in report.outcomes) == [
        ("dataset", "done"),
        ("run", "done"),
        ("run", "done"),
    ]
    (dataset_dir,) = (tmp_path / "datasets").iterdir()
    assert json.loads((dataset_dir / "done.json").read_text())["summary"]["n_steps"] == 200
    results = pd.read_csv(report.results_path)
    assert set(results["timestep"]) == {0, 30, 60} and set(results["mode"]) == {"offline"}


def test_noise_level_wraps_the_env(tmp_path):
    from sb3_dbrm.wrappers import RandomActionWrapper

    env = make_env("CartPole-v1", 0.2)
    assert isinstance(env, RandomActionWrapper) and env.noise_level == 0.2
    assert not isinstance(make_env("CartPole-v1", 0.0), RandomActionWrapper)
    spec = tiny_spec(grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "noise_level": [0.3]})
    report = run_sweep(parse_spec(spec), tmp_path, progress=False)
    assert set(pd.read_csv(report.results_path)["noise_level"]) == {0.3}


def test_lock_is_released_when_its_holder_dies(tmp_path):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.lockf(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)",
            str(tmp_path / "lock"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    with task_lock(tmp_path) as held:
        assert not held
    holder.kill()
    holder.wait()
    with task_lock(tmp_path) as held:
        assert held


def _cli(spec: Path, out: Path) -> list[str]:
    # one SB3 model per run: these tests count runs killed mid-grid (the fleet engine's are in test_fleet_sweep.py)
    return [sys.executable, "-m", "sb3_dbrm", "run", str(spec), "--out", str(out), "--workers", "1", "--engine", "sb3"]


def test_killed_sweep_restarts_where_it_stopped(tmp_path):
    spec = write_spec(
        tmp_path / "spec.yml", tiny_spec(grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": list(range(6))})
    )
    out = tmp_path / "out"
    first = subprocess.Popen(_cli(spec, out), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not done_runs(out) and time.monotonic() < deadline and first.poll() is None:
        time.sleep(0.02)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    finished = done_runs(out)
    assert 1 <= len(finished) < 6, "the sweep should be killed mid-grid"

    second = subprocess.run(_cli(spec, out), capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert f"{len(finished)} finished before" in second.stderr
    after = done_runs(out)
    assert len(after) == 6
    assert {run: after[run] for run in finished} == finished  # completed runs not redone
    for run in (out / "tiny").glob("*/"):
        assert [path.name for path in (run / "tb").iterdir()] == ["DBRM_1"]  # the interrupted run restarted clean
    assert len(pd.read_csv(out / "tiny" / "results.csv")) == 6 * 3


def test_two_runners_share_the_grid(tmp_path):
    spec = write_spec(
        tmp_path / "spec.yml", tiny_spec(grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": list(range(4))})
    )
    out = tmp_path / "out"
    runners = [
        subprocess.Popen(_cli(spec, out), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True) for _ in range(2)
    ]
    logs = [runner.communicate(timeout=300)[1] for runner in runners]
    assert [runner.returncode for runner in runners] == [0, 0], logs
    done_by = [{line.split()[3] for line in log.splitlines() if line.split()[1:3] == ["done", "run"]} for log in logs]
    assert not done_by[0] & done_by[1]  # no run done twice
    assert len(done_by[0] | done_by[1]) == len(done_runs(out)) == 4


def test_ray_executor(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        report = run_sweep(parse_spec(tiny_spec()), tmp_path, executor="ray", progress=False)
    finally:
        ray.shutdown()
    assert [outcome.status for outcome in report.outcomes] == ["done", "done"]
    assert len(pd.read_csv(report.results_path)) == 2 * 3


class HeldPool:
    """A pool that runs tasks in the order submitted, except the datasets of one env, collected last of all."""

    def __init__(self, held_env: str) -> None:
        self.held_env, self.queue, self.log = held_env, [], []

    @staticmethod
    def name(task) -> tuple[str, str]:
        from sb3_dbrm.experiments.fleet_datasets import DatasetGroup

        if isinstance(task, DatasetGroup):
            return "datasets", task.datasets[0].env_id
        return "fleet", task.runs[0].env_id

    def submit(self, function, task, root) -> None:
        self.queue.append((function, task, root))
        self.log.append(("submit", *self.name(task)))

    def completed(self):
        while self.queue:
            held = [self.name(task) == ("datasets", self.held_env) for _, task, _ in self.queue]
            function, task, root = self.queue.pop(held.index(False) if False in held else 0)
            self.log.append(("done", *self.name(task)))
            yield task, function(task, root)


def fake_tasks(monkeypatch, pool, failing: str | None = None) -> None:
    """The sweep runner on ``pool``, with collections and fleets that finish at once (those of env ``failing`` fail)."""
    from contextlib import contextmanager

    from sb3_dbrm.experiments import runner
    from sb3_dbrm.experiments.runs import Outcome

    @contextmanager
    def executor(*args):
        yield pool

    def collect(group, root):
        status = "failed" if group.datasets[0].env_id == failing else "done"
        return [Outcome("dataset", d.dataset_id, status, summary={"n_steps": 50, "n_episodes": 1}) for d in group.datasets]

    def train(group, root):
        summary = {"mc_return": 0.0, "ci_low": 0.0, "ci_high": 0.0, "timestep": 100}
        return [Outcome("run", run.run_id, "done", summary=summary) for run in group.runs]

    monkeypatch.setattr(runner, "task_pool", executor)
    monkeypatch.setattr(runner, "execute_dataset_fleet", collect)
    monkeypatch.setattr(runner, "execute_fleet", train)


@pytest.mark.parametrize("failing", [None, "Acrobot-v1"])
def test_a_fleet_trains_as_soon_as_its_datasets_are_collected(failing, tmp_path, monkeypatch):

    envs = ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"]
    spec = parse_spec(
        tiny_spec(mode="offline", grid={"algo": ["dbrm"], "env": envs, "seed": [0, 1]}, dataset={"algo": "dqn", "n_steps": 50})
    )
    pool = HeldPool(held_env="MountainCar-v0")

    fake_tasks(monkeypatch, pool, failing)
    report = run_sweep(spec, tmp_path, workers=2, progress=False, engine="fleet")
    log = pool.log
    # every collection is submitted first; the CartPole and Acrobot fleets train before MountainCar's datasets are in
    assert [entry[1] for entry in log[:3]] == ["datasets"] * 3
    held = log.index(("done", "datasets", "MountainCar-v0"))
    assert log.index(("done", "fleet", "CartPole-v1")) < held
    assert log.index(("submit", "fleet", "MountainCar-v0")) > held
    statuses = {(o.kind, o.task_id): o.status for o in report.outcomes}
    assert len(statuses) == 12
    for run in spec.runs:
        assert statuses[("run", run.run_id)] == ("failed" if run.env_id == failing else "done")
    if failing:  # the runs on a failed dataset fail with it, and no fleet is trained for them
        assert ("submit", "fleet", failing) not in log
        assert all(o.error.startswith("its dataset") for o in report.outcomes if o.kind == "run" and o.status == "failed")
    else:
        assert log.index(("done", "fleet", "Acrobot-v1")) < held


class FifoPool:
    """A pool that finishes tasks in the order submitted, logging each submission and end."""

    def __init__(self) -> None:
        self.queue, self.log = [], []

    @staticmethod
    def name(task) -> tuple[str, ...]:
        from sb3_dbrm.experiments.fleet_datasets import DatasetGroup

        if isinstance(task, DatasetGroup):
            return "datasets", task.sweep, task.datasets[0].env_id
        return "fleet", task.runs[0].sweep, task.runs[0].env_id

    def submit(self, function, task, root) -> None:
        self.queue.append((function, task, root))
        self.log.append(("submit", *self.name(task)))

    def completed(self):
        while self.queue:
            function, task, root = self.queue.pop(0)
            self.log.append(("done", *self.name(task)))
            yield task, function(task, root)


def test_sweeps_run_together_fill_the_workers_and_start_collections_and_large_tasks_first(tmp_path, monkeypatch):

    from sb3_dbrm.experiments import run_sweeps

    envs = ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"]
    online = parse_spec(tiny_spec(name="first", grid={"algo": ["dbrm"], "env": envs, "seed": [0, 1]}))
    offline = parse_spec(
        tiny_spec(
            name="second",
            n_timesteps=1_000,
            mode="offline",
            grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]},
            dataset={"algo": "dqn", "n_steps": 50},
        )
    )
    pool = FifoPool()

    fake_tasks(monkeypatch, pool)
    seen, ended = [], []

    def task_ended(name: str) -> None:  # each task once, after all its outcomes
        ended.append((name, len(seen)))

    first, second = run_sweeps(
        [online, offline],
        tmp_path,
        workers=2,
        progress=False,
        engine="fleet",
        on_outcome=lambda *args: seen.append(args),
        on_task=task_ended,
    )
    submitted = [entry[1:] for entry in pool.log if entry[0] == "submit"]
    # the second sweep's collection first, though its sweep comes second; then its fleet, the largest (2 x 1 000
    # steps against 2 x 150), as soon as a worker frees up; the first sweep's three fleets after it, in order
    assert submitted == [
        ("datasets", "second", "CartPole-v1"),
        ("fleet", "first", "CartPole-v1"),
        ("fleet", "second", "CartPole-v1"),
        ("fleet", "first", "Acrobot-v1"),
        ("fleet", "first", "MountainCar-v0"),
    ]
    # never more tasks out than workers
    running = 0
    for entry in pool.log:
        running += 1 if entry[0] == "submit" else -1
        assert running <= 2
    assert len(first.outcomes) == 6 and len(second.outcomes) == 2 + 2
    assert [name for name, _ in seen].count("first") == 6 and [name for name, _ in seen].count("second") == 4
    assert second.seconds >= 0 and first.seconds >= second.seconds >= 0
    # in the order they ended (FIFO: as submitted), each after its 1 (collection) or 2 (fleet) outcomes
    assert ended == [("second", 2), ("first", 4), ("second", 6), ("first", 8), ("first", 10)]
    with pytest.raises(ValueError, match="distinct names"):
        run_sweeps([online, online], tmp_path, progress=False)
