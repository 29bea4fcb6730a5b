"""The sweep runner's fleet engine: grouping, the on-disk layout and tidy CSV of the SB3 engine, resumption."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.experiments import parse_spec, run_sweep
from sb3_dbrm.experiments.fleet_runs import FLEETS_FOLDER, fleet_supports, group_runs
from sb3_dbrm.experiments.sweep import main

TINY = dict(learning_starts=50, buffer_size=1_000)


def spec(**changes) -> dict:
    raw = {
        "name": "tiny",
        "n_timesteps": 150,
        "n_evals": 3,
        "eval_episodes": 3,
        "grid": {"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "noise_level": [0.0, 0.2], "seed": [0, 1]},
        "hyperparams": {"dqn": {**TINY, "target_update_interval": 50}, "dbrm": TINY},
    }
    raw.update(changes)
    return raw


def test_runs_that_differ_in_seed_and_member_keys_share_a_fleet() -> None:
    runs = parse_spec(spec()).runs
    groups = group_runs(runs)
    # one fleet per algorithm: 2 noise levels x 2 seeds
    assert sorted(len(group.runs) for group in groups) == [4, 4]
    for group in groups:
        assert group.vary == {"noise_level": [0.0, 0.2]}
        assert group.seeds == (0, 1)
        assert [(run.noise_level, run.seed) for run in group.runs] == [(0.0, 0), (0.0, 1), (0.2, 0), (0.2, 1)]
    # not a full grid: one fleet per variant
    partial = group_runs([run for run in runs if not (run.algo == "dbrm" and run.noise_level == 0.2 and run.seed == 1)])
    assert sorted(len(group.runs) for group in partial) == [1, 2, 4]
    # a different shared hyperparameter splits the fleet
    other = parse_spec(spec(hyperparams={"dqn": {**TINY, "target_update_interval": 20}, "dbrm": TINY})).runs
    assert len(group_runs([*runs[:1], *[run for run in other if run.algo == "dqn"][:1]])) == 2


def test_fleet_engine_supports_mlp_runs_only() -> None:
    runs = parse_spec(spec(hyperparams={"dqn": {**TINY, "n_steps": 3}, "dbrm": TINY})).runs
    assert {run.algo: fleet_supports(run) for run in runs} == {"dqn": False, "dbrm": True}


def test_fleet_sweep_writes_the_sb3_layout_and_resumes(tmp_path: Path) -> None:
    raw = spec(grid={"algo": ["pnorm_dbrm"], "env": ["CartPole-v1"], "p": [2, 10], "seed": [0, 1]})
    raw["hyperparams"] = {"pnorm_dbrm": TINY}
    report = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine="fleet")
    assert [outcome.status for outcome in report.outcomes] == ["done"] * 4
    results = pd.read_csv(report.results_path)
    assert len(results) == 4 * 3
    assert set(results["p"]) == {2, 10}
    expected_columns = {"timestep", "mc_return", "ci_low", "ci_high", "loss", "bellman_residual", "terminations", "q0"}
    assert expected_columns <= set(results.columns)
    last = results[results["timestep"] == 150]
    assert last["action_gap"].notna().all() and last["q0"].notna().all()
    # evaluations after training have their training statistics
    assert results.loc[results["timestep"] > 0, "loss"].notna().all()
    for folder in (tmp_path / "tiny").iterdir():
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        assert {"config.json", "done.json", "evaluations.npz", "model.zip", "results.csv", "tb"} <= {
            path.name for path in folder.iterdir()
        }
        assert json.loads((folder / "done.json").read_text())["engine"] == "fleet"
        model = PNormDBRM.load(folder / "model.zip")
        assert model.p == json.loads((folder / "config.json").read_text())["hyperparams"]["p"]
        evaluations = np.load(folder / "evaluations.npz")
        assert list(evaluations["timesteps"]) == [0, 75, 150]
    # the checkpoints are deleted once their runs are done
    assert (tmp_path / "tiny" / FLEETS_FOLDER).is_dir() and not list((tmp_path / "tiny" / FLEETS_FOLDER).iterdir())
    # a second invocation finds everything done
    again = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine="fleet")
    assert again.n_skipped == 4 and not again.outcomes


def test_fleet_and_sb3_engines_write_the_same_columns(tmp_path: Path) -> None:
    raw = spec(grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0]})
    fleet = pd.read_csv(run_sweep(parse_spec(raw), tmp_path / "fleet", progress=False, engine="fleet").results_path)
    sb3 = pd.read_csv(run_sweep(parse_spec(raw), tmp_path / "sb3", progress=False, engine="sb3").results_path)
    assert list(fleet.columns) == list(sb3.columns)
    assert list(fleet["timestep"]) == list(sb3["timestep"])
    # the same network initialization: the evaluation before training plays the same episodes
    assert fleet["mc_return"].iloc[0] == sb3["mc_return"].iloc[0]
    assert isinstance(DBRM.load(tmp_path / "fleet" / "tiny" / fleet["run_id"].iloc[0] / "model.zip"), DBRM)


def test_offline_sweep_on_the_fleet(tmp_path: Path) -> None:
    raw = spec(
        mode="offline",
        grid={"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]},
        dataset={"algo": "dqn", "policy": "learning", "n_steps": 300, "hyperparams": {**TINY, "target_update_interval": 50}},
    )
    report = run_sweep(parse_spec(raw), tmp_path, progress=False, engine="fleet")
    assert sum(outcome.status == "done" for outcome in report.outcomes if outcome.kind == "run") == 4
    results = pd.read_csv(report.results_path)
    assert set(results["timestep"]) == {0, 75, 150}
    assert results.loc[results["timestep"] > 0, "loss"].notna().all()


@pytest.mark.parametrize("engine", ["fleet", "sb3", "gpu"])
def test_cli_engine_flag(engine: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "spec.yml"
    import yaml

    path.write_text(yaml.safe_dump(spec(n_timesteps=60, grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0]})))
    if engine == "gpu":
        with pytest.raises(SystemExit) as error:
            main([str(path), "--out", str(tmp_path / "out"), "--engine", engine, "--no-progress"])
        assert error.value.code == 2
        assert "invalid choice: 'gpu'" in capsys.readouterr().err
        assert not (tmp_path / "out").exists()
    else:
        assert main([str(path), "--out", str(tmp_path / "out"), "--engine", engine, "--workers", "1", "--no-progress"]) == 0


def test_killed_fleet_sweep_resumes_to_the_same_results(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    import yaml

    raw = spec(n_timesteps=1_200, grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]})
    path = tmp_path / "spec.yml"
    path.write_text(yaml.safe_dump(raw))

    def command(out: Path) -> list[str]:
        return [sys.executable, "-m", "sb3_dbrm", "run", str(path), "--out", str(out), "--engine", "fleet", "--no-progress"]

    subprocess.run(command(tmp_path / "straight"), check=True)
    process = subprocess.Popen(command(tmp_path / "killed"))
    deadline = time.time() + 120
    while process.poll() is None and time.time() < deadline:
        if list((tmp_path / "killed" / "tiny" / FLEETS_FOLDER).glob("*/fleet_checkpoint.pt")):
            break
        time.sleep(0.01)
    assert process.poll() is None, "the sweep ended before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (tmp_path / "killed" / "tiny" / "results.csv").exists()
    subprocess.run(command(tmp_path / "killed"), check=True)
    straight = pd.read_csv(tmp_path / "straight" / "tiny" / "results.csv")
    resumed = pd.read_csv(tmp_path / "killed" / "tiny" / "results.csv")
    pd.testing.assert_frame_equal(straight, resumed)


@pytest.mark.parametrize("engine", ["sb3", "fleet"])
def test_both_engines_replace_the_training_time_limit(engine: str, tmp_path: Path) -> None:
    from sb3_dbrm.experiments.results import read_scalars

    # an untrained agent never reaches MountainCar's goal: every training episode runs to the time limit
    raw = spec(n_timesteps=600, grid={"algo": ["dqn", "dbrm"], "env": ["MountainCar-v0"], "seed": [0]}, max_episode_steps=250)
    report = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine=engine)
    assert [outcome.status for outcome in report.outcomes] == ["done", "done"]
    for folder in (tmp_path / "tiny").glob("*_seed0"):
        assert json.loads((folder / "config.json").read_text())["max_episode_steps"] == 250
        scalars = read_scalars(folder / "tb")
        lengths = scalars.loc[scalars["tag"] == "rollout/ep_len_mean", "value"]
        assert len(lengths) and set(lengths) == {250.0}, folder.name  # not MountainCar's registered 200
    # evaluation keeps its own cap (1 000 steps, on top of the env's registered 200)
    assert set(pd.read_csv(report.results_path)["ep_length"]) == {200.0}


def test_runs_with_another_time_limit_train_in_another_fleet() -> None:
    runs = [run for limit in (None, 250) for run in parse_spec(spec(max_episode_steps=limit)).runs if run.algo == "dbrm"]
    groups = group_runs(runs)
    assert len(groups) == 2 and {group.runs[0].max_episode_steps for group in groups} == {None, 250}


class _Killed(Exception):
    pass


@pytest.mark.parametrize("kind", ["run", "learning dataset", "acting dataset"])
def test_a_resumed_fleet_counts_the_seconds_of_the_attempt_it_resumed(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A fleet killed after a checkpoint and resumed: its seconds are the earlier attempt's up to it, and this one's."""
    from sb3_dbrm.fleet import collect
    from sb3_dbrm.fleet.fleet import Fleet

    dqn = {**TINY, "target_update_interval": 50}
    if kind == "run":
        raw = spec(n_timesteps=300, grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]})
    else:
        policy = {"policy": "learning"} if kind == "learning dataset" else {"policy": "trained", "train_timesteps": 100}
        dataset = {"algo": "dqn", "n_steps": 300, "hyperparams": dqn, **policy}
        raw = spec(mode="offline", grid={"algo": ["dbrm"], "env": ["CartPole-v1"], "seed": [0, 1]}, dataset=dataset)

    if kind == "acting dataset":  # killed while acting, after the learning
        save_acting = collect._atomic_save

        def save_acting_as_if_slow_then_die(state: dict, path: Path) -> None:
            save_acting({**state, "seconds": state["seconds"] + 1_000.0}, path)
            raise _Killed

        monkeypatch.setattr(collect, "_atomic_save", save_acting_as_if_slow_then_die)
    else:
        save = Fleet.save_checkpoint

        def save_as_if_slow_then_die(self: Fleet, folder: Path) -> Path:
            self._made_at -= 1_000.0  # as if this attempt had worked 1 000 s more before its first checkpoint
            save(self, folder)
            raise _Killed

        monkeypatch.setattr(Fleet, "save_checkpoint", save_as_if_slow_then_die)
    killed = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine="fleet")
    task_kind = "run" if kind == "run" else "dataset"
    assert {outcome.status for outcome in killed.outcomes if outcome.kind == task_kind} == {"failed"}
    monkeypatch.undo()
    report = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine="fleet")
    outcomes = [outcome for outcome in report.outcomes if outcome.kind == task_kind]
    assert [outcome.status for outcome in outcomes] == ["done", "done"]
    folder = tmp_path / ("tiny" if kind == "run" else "datasets")
    markers = [json.loads(path.read_text()) for path in folder.glob("*/done.json")]
    assert len(markers) == 2
    for marker in markers:
        # the earlier attempt's 1 000 s are counted, then shared out over the fleet's two members
        assert 1_000 < marker["fleet_seconds"] < 1_000 + report.seconds + 60
        assert marker["seconds"] == pytest.approx(marker["fleet_seconds"] / 2)
    assert sum(outcome.seconds for outcome in outcomes) == pytest.approx(markers[0]["fleet_seconds"])
