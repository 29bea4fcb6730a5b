"""The zoo command: rl-zoo3's scripts with this package's algorithms, run as a user would, for a few hundred steps."""

import argparse
import importlib.metadata
import importlib.util
import re
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from huggingface_sb3 import EnvironmentName
from optuna.trial import FixedTrial, TrialState
from rl_zoo3 import ALGOS
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from torch import nn

from sb3_dbrm import DBRM, DSBRM, DoubleDQN, PNormDBRM
from sb3_dbrm.zoo import HYPERPARAMS_DIR, ZooExperimentManager, hyperparams_path
from sb3_dbrm.zoo.cli import main, portable_args
from sb3_dbrm.zoo.samplers import sample_dbrm_params, sample_pnorm_dbrm_params
from sb3_dbrm.zoo.validation import accepts

# Short runs: learning starts after 100 steps, one thread (the tiny networks run fastest so)
SHORT = "-n 200 --num-threads 1 --seed 0"
PARAMS = "-params learning_starts:100"


def zoo(command: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    """Run ``python -m sb3_dbrm.zoo COMMAND`` in ``cwd``, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "sb3_dbrm.zoo", *shlex.split(command)], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


def ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def saved(path: Path) -> dict:
    """A config.yml or args.yml that rl-zoo3 wrote (an OrderedDict dumped by PyYAML)."""
    return dict(yaml.load(path.read_text(), Loader=yaml.UnsafeLoader))


def run_dir(logs: Path, algo: str, env_id: str) -> Path:
    return logs / algo / f"{EnvironmentName(env_id)}_1"


def requires(env_id: str) -> pytest.MarkDecorator:
    return pytest.mark.skipif(env_id not in gym.registry, reason=f"{env_id} is not registered")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A folder where ``train --algo dbrm --env CartPole-v1`` ran, with evaluations (for enjoy and the plots)."""
    cwd = tmp_path_factory.mktemp("zoo")
    ok(zoo(f"train --algo dbrm --env CartPole-v1 {SHORT} --eval-freq 100 --eval-episodes 2 {PARAMS}", cwd))
    return cwd


def test_train_dbrm_uses_the_project_yaml(trained):
    folder = run_dir(trained / "logs", "dbrm", "CartPole-v1")
    assert (folder / "CartPole-v1.zip").is_file()
    assert (folder / "evaluations.npz").is_file()
    config = saved(folder / "CartPole-v1" / "config.yml")
    # sb3_dbrm/hyperparams/dbrm.yml (the policy and the budget: every other setting the class default), and -params
    assert config == {"policy": "MlpPolicy", "n_timesteps": 50_000.0, "learning_starts": 100}, config  # -n: not saved
    model = DBRM.load(folder / "CartPole-v1.zip", device="cpu")
    assert model.batch_size == 128 and model.exploration_initial_eps == 1.0 and model.learning_starts == 100
    assert "sb3_dbrm.zoo train" in (folder / "CartPole-v1" / "command.txt").read_text()


@pytest.mark.parametrize(
    "algo, env_id, extra",
    [
        pytest.param("pnorm_dbrm", "Acrobot-v1", f"{PARAMS} p:6", id="pnorm_dbrm-p6"),
        pytest.param(
            "dbrm",
            "sb3_dbrm/NoisyCartPole-v1",
            # the workers of a SubprocVecEnv find the noisy ids too
            f"--env-kwargs noise_level:0.2 --vec-env subproc {PARAMS} n_envs:2",
            marks=requires("sb3_dbrm/NoisyCartPole-v1"),
            id="dbrm-noisy-subproc",
        ),
        pytest.param(
            "pnorm_dbrm",
            "sb3_dbrm/NoisyMountainCar-v0",
            f"--save-freq 100 -P {PARAMS}",
            marks=requires("sb3_dbrm/NoisyMountainCar-v0"),
            id="pnorm_dbrm-noisy-checkpoints",
        ),
        # The thesis's Q-learning arm, from this project's dqn.yml
        pytest.param("dqn", "CartPole-v1", f"-conf {shlex.quote(str(HYPERPARAMS_DIR / 'dqn.yml'))} {PARAMS}", id="dqn-thesis"),
    ],
)
def test_train(algo, env_id, extra, tmp_path):
    result = ok(zoo(f"train --algo {algo} --env {env_id} {SHORT} --eval-freq -1 {extra}", tmp_path))
    assert f"Loading hyperparameters from: {hyperparams_path(algo)}" in result.stdout
    folder = run_dir(tmp_path / "logs", algo, env_id)
    name = EnvironmentName(env_id)
    assert (folder / f"{name}.zip").is_file()
    config = saved(folder / name / "config.yml")
    args = saved(folder / name / "args.yml")
    assert config["learning_starts"] == 100
    if algo == "pnorm_dbrm" and env_id == "Acrobot-v1":
        assert config["p"] == 6
    if algo == "dqn":
        assert config["target_update_interval"] == 500
    if "--env-kwargs" in extra:
        assert args["env_kwargs"] == {"noise_level": 0.2}
        assert "env_kwargs={'noise_level': 0.2}" in result.stdout
        assert {path.name for path in folder.glob("*.monitor.csv")} == {"0.monitor.csv", "1.monitor.csv"}
    if "--save-freq" in extra:
        assert (folder / "rl_model_100_steps.zip").is_file()


def test_enjoy(trained):
    result = ok(zoo("enjoy --algo dbrm --env CartPole-v1 -f logs -n 600 --no-render", trained))
    # the agent trained above, played for 600 steps: its episodes, and rl-zoo3's summary of them
    assert f"Loading {Path('logs') / 'dbrm' / 'CartPole-v1_1' / 'CartPole-v1.zip'}" in result.stdout
    rewards = [float(value) for value in re.findall(r"^Episode Reward: ([\d.]+)$", result.stdout, re.MULTILINE)]
    lengths = [int(value) for value in re.findall(r"^Episode Length (\d+)$", result.stdout, re.MULTILINE)]
    assert rewards and rewards == [float(length) for length in lengths] and sum(lengths) <= 600
    summary = re.search(r"^(\d+) Episodes\nMean reward: ([\d.]+) \+/- ", result.stdout, re.MULTILINE)
    assert summary and int(summary[1]) == len(rewards) and float(summary[2]) == pytest.approx(np.mean(rewards), abs=0.01)


def test_plot_train_saves_a_file(trained):
    pytest.importorskip("seaborn")  # rl-zoo3's plots need it (its "plots" extra)
    result = ok(zoo("plot_train -a dbrm -e CartPole-v1 -f logs -w 1 --savefig figures/train.png", trained))
    assert f"Saved {Path('figures') / 'train.png'}" in result.stdout
    _assert_png(trained / "figures" / "train.png")


def test_all_plots_and_record_video(trained, monkeypatch):
    # In this process: the subprocess runs above already show the command line works
    pytest.importorskip("seaborn")
    pytest.importorskip("moviepy")
    monkeypatch.chdir(trained)
    assert main(shlex.split("all_plots -a dbrm -e CartPole-v1 -f logs --no-display --savefig figures/eval.png")) == 0
    _assert_png(trained / "figures" / "eval.png")
    assert main(shlex.split("record_video --algo dbrm --env CartPole-v1 -f logs -n 20 -o videos")) == 0
    # the final model, its first 20 steps
    (video,) = (trained / "videos").glob("*.mp4")
    assert video.name == "final-model-dbrm-CartPole-v1-step-0-to-step-20.mp4"
    assert video.read_bytes()[4:8] == b"ftyp" and video.stat().st_size > 2_000


@pytest.mark.parametrize(
    "algo, env_id, extra",
    [
        ("pnorm_dbrm", "CartPole-v1", ""),
        # the training envs carry second samples (DoubleSampleWrapper inside Monitor); the evaluation env does not
        ("dsbrm", "sb3_dbrm/NoisyCartPole-v1", "--env-kwargs noise_level:0.2"),
        ("double_dqn", "CartPole-v1", f"-conf {shlex.quote(str(HYPERPARAMS_DIR / 'dqn.yml'))}"),
    ],
)
def test_every_algorithm_trains_enjoys_and_plots(algo, env_id, extra, tmp_path, monkeypatch, capsys):
    # In this process (the subprocess runs above show the command line works); dbrm's are the tests above
    monkeypatch.chdir(tmp_path)
    train = f"train --algo {algo} --env {env_id} {SHORT} --eval-freq 100 --eval-episodes 2 {PARAMS} {extra}"
    assert main(shlex.split(train)) == 0
    name = EnvironmentName(env_id)
    assert (run_dir(tmp_path / "logs", algo, env_id) / f"{name}.zip").is_file()
    if algo == "dsbrm":
        assert f"Loading hyperparameters from: {hyperparams_path('dsbrm')}" in capsys.readouterr().out
    assert main(shlex.split(f"enjoy --algo {algo} --env {env_id} -f logs -n 100 --no-render")) == 0
    assert re.search(r"^\d+ Episodes\nMean reward: ", capsys.readouterr().out, re.MULTILINE)
    if importlib.util.find_spec("seaborn") is None:
        return
    assert main(shlex.split(f"plot_train -a {algo} -e {env_id} -f logs -w 1 --savefig figures/train.png")) == 0
    _assert_png(tmp_path / "figures" / "train.png")
    assert main(shlex.split(f"all_plots -a {algo} -e {env_id} -f logs --no-display --savefig figures/eval.png")) == 0
    assert algo.upper() in capsys.readouterr().out  # the results table's column
    _assert_png(tmp_path / "figures" / "eval.png")


def test_dsbrm_trains_on_second_samples(tmp_path, monkeypatch):
    # In this process, to look at the envs the zoo built
    monkeypatch.chdir(tmp_path)
    manager = ZooExperimentManager(
        argparse.Namespace(), "dsbrm", "sb3_dbrm/NoisyCartPole-v1", str(tmp_path / "logs"), n_timesteps=10, seed=0
    )
    train_env, eval_env = manager.create_envs(1), manager.create_envs(1, eval_env=True)
    from stable_baselines3.common.monitor import Monitor

    from sb3_dbrm.wrappers import DoubleSampleWrapper

    # Monitor outside, the second sample below it: the episode statistics see the first sample only
    assert isinstance(train_env.envs[0], Monitor) and isinstance(train_env.envs[0].env, DoubleSampleWrapper)
    assert train_env.env_is_wrapped(DoubleSampleWrapper) == [True]
    assert eval_env.env_is_wrapped(DoubleSampleWrapper) == [False]


def _assert_png(path: Path) -> None:
    """A PNG image of a real figure (a blank 640x480 canvas is about 2 kB)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert int.from_bytes(data[16:20], "big") >= 320 and int.from_bytes(data[20:24], "big") >= 240
    assert len(data) > 10_000


OPTIMIZE = "-optimize --n-evaluations 1 --eval-episodes 2 --no-optim-plots"


def test_optimize_two_trials(tmp_path):
    command = (
        f"train --algo pnorm_dbrm --env CartPole-v1 {OPTIMIZE} --n-trials 2 --sampler tpe --pruner median {SHORT} {PARAMS}"
    )
    result = ok(zoo(command, tmp_path))
    finished = re.findall(r"Trial (\d+) finished with value: \S+ and parameters: (\{.*?\})", result.stderr)
    assert [number for number, _ in finished] == ["0", "1"]
    for _, params in finished:
        assert "'p':" in params and "target_update_interval" not in params
    (report,) = (tmp_path / "logs" / "pnorm_dbrm").glob("report_CartPole-v1_2-trials-200-tpe-median_*.csv")
    assert len(report.read_text().strip().splitlines()) == 3  # header and two trials


def test_two_processes_share_one_sqlite_study(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    command = (
        f"train --algo dbrm --env CartPole-v1 {OPTIMIZE} --n-trials 1 --storage {shlex.quote(storage)} --study-name shared"
    )
    # Started together on a new database: both must find the study (its tables are made only once)
    workers = [
        subprocess.Popen(
            [sys.executable, "-m", "sb3_dbrm.zoo", *shlex.split(f"{command} -n 200 --num-threads 1 --seed {seed} {PARAMS}")],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (1, 2)
    ]
    reported = []
    for worker in workers:
        stdout, stderr = worker.communicate(timeout=180)
        assert worker.returncode == 0, stdout[-3000:] + stderr[-3000:]
        (number,) = re.findall(r"Trial (\d+) finished", stderr)  # each reports its own trial
        reported.append(number)
    assert sorted(reported) == ["0", "1"]
    study = optuna.load_study(study_name="shared", storage=storage)
    assert len(study.get_trials(states=(TrialState.COMPLETE,))) == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (("--algo", "dbrn"), "invalid choice: 'dbrn'"),
        (("--env", "CartPol-v1"), "env id 'CartPol-v1' is not registered; did you mean 'CartPole-v1'"),
        (("-params", "target_update_interva:500"), "unknown hyperparameter 'target_update_interva' (did you mean"),
        (("-params", "batch_size:'32'"), "batch_size='32' is a str, but batch_size takes int"),
        (("-params", "learning_rate:'5e-4'"), "write !!float 5e-4"),
        (("-params", "target_update_interval:500"), "DBRM has no target network"),
        (("-params", "tau:0.5"), "`tau` must be None"),
        (("-params", "seed:3"), "seed is set by the --seed flag"),
        (("-params", "policy:'MlpPolicyy'"), "unknown policy 'MlpPolicyy' for dbrm; one of CnnPolicy, MlpPolicy"),
        (("-params", "policy_kwargs:'dict(activation_fn=nn.Tanhh)'"), "has no attribute 'Tanhh'"),
        (("--env", "Pendulum-v1"), "Hyperparameters not found for dbrm-Pendulum-v1"),
        (("-conf", "missing.yml"), "hyperparameter file not found: missing.yml"),
        (("-n", "-5"), "-n/--n-timesteps must be an integer >= 1 (got -5)"),
        (("--eval-episodes", "0"), "--eval-episodes must be an integer >= 1 (got 0)"),
        (("-optimize", "--n-trials", "0"), "--n-trials must be an integer >= 1 (got 0)"),
        (("--env-kwargs", "bogus:1"), "--env-kwargs: CartPole-v1 does not take {'bogus': 1}: TypeError:"),
        (("--env-kwargs", "noise_level:high"), "--env-kwargs noise_level:high: the value 'high' is not a Python expression"),
        (("-params", "gamma:2"), "`gamma` must be a number in [0, 1] (got 2)"),
        (("-params", "batch_size:0"), "`batch_size` must be an integer >= 1 (got 0)"),
        (("-params", "n_steps:10.5"), "n_steps=10.5 is a float, but n_steps takes int"),
        (("-i", "none.zip"), "-i/--trained-agent none.zip: expected the path of a saved agent"),
        (
            ("--env", "sb3_dbrm/NoisyCartPole-v1", "--env-kwargs", "noise_level:2"),
            "does not take {'noise_level': 2}: ValueError: `noise_level` must be a number in [0, 1] (got 2)",
        ),
    ],
)
def test_refused_before_anything_is_written(args, message, tmp_path, capsys):
    argv = ["train", "--algo", "dbrm", "--env", "CartPole-v1", "-f", str(tmp_path / "logs"), *args]
    with pytest.raises(SystemExit) as exit_info:  # argparse's own refusals exit
        sys.exit(main(argv))
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_dqn_entries_follow_the_same_rules(tmp_path, capsys):
    argv = ["train", "--algo", "dqn", "--env", "CartPole-v1", "-f", str(tmp_path / "logs"), "-params", "max_grad_norm:-1"]
    assert main([*argv, "-conf", str(hyperparams_path("dqn"))]) == 2
    assert "dqn rejects these hyperparameters: `max_grad_norm` must be a number > 0 (got -1)" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        ("-f nologs", "-f nologs: no such folder; no trained dbrm agent for CartPole-v1 there"),
        ("-f logs --env Acrobot-v1", "no trained dbrm agent for Acrobot-v1 there"),
        ("-f logs -n -5", "-n/--n-timesteps must be an integer >= 1 (got -5)"),
        ("-f logs --env-kwargs bogus:1", "--env-kwargs: CartPole-v1 does not take {'bogus': 1}"),
    ],
)
def test_enjoy_refuses_a_missing_agent(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "logs").mkdir()
    assert main(["enjoy", "--algo", "dbrm", "--env", "CartPole-v1", *shlex.split(args)]) == 2
    error = capsys.readouterr().err
    assert message in error and "Traceback" not in error
    assert list((tmp_path / "logs").iterdir()) == []


def test_refused_entry_in_a_yaml_file(tmp_path, capsys):
    conf = tmp_path / "mine.yml"
    conf.write_text("CartPole-v1:\n  policy: MlpPolicy\n  n_timesteps: !!float 1e3\n  learning_rat: !!float 1e-3\n")
    assert (
        main(["train", "--algo", "pnorm_dbrm", "--env", "CartPole-v1", "-f", str(tmp_path / "logs"), "-conf", str(conf)]) == 2
    )
    error = capsys.readouterr().err
    assert f"pnorm_dbrm on CartPole-v1 ({conf})" in error
    assert "unknown hyperparameter 'learning_rat' (did you mean 'learning_rate'?)" in error
    assert "allowed: batch_size, buffer_size" in error and "p, policy" in error
    assert not (tmp_path / "logs").exists()


def test_refused_search_creates_no_study(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    argv = ["train", "--algo", "dbrm", "-optimize", "--storage", storage, "-f", str(tmp_path / "logs"), "-params", "tau:1.0"]
    assert main(argv) == 2
    assert "`tau` must be None" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_refusal_exits_non_zero_from_the_shell(tmp_path):
    result = zoo("train --algo pnorm_dbrm --env CartPole-v1 -params p:0.5", tmp_path)
    assert result.returncode == 2
    assert "sb3-dbrm-zoo train: error:" in result.stderr and "`p` must be a finite number >= 1 (got 0.5)" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "logs").exists()


def test_failed_setup_leaves_no_run_folder(tmp_path, monkeypatch):
    logs = tmp_path / "logs"
    (logs / "dbrm").mkdir(parents=True)

    def fail(*args, **kwargs):
        raise RuntimeError("the env failed after the run folder was made")

    # a failure that no check foresees, once rl-zoo3 has made the run folder
    monkeypatch.setattr(ZooExperimentManager, "create_envs", fail)
    with pytest.raises(RuntimeError, match="after the run folder was made"):
        main(["train", "--algo", "dbrm", "--env", "CartPole-v1", "-f", str(logs)])
    assert [path.name for path in logs.iterdir()] == ["dbrm"]  # what was there stays; the new run folder is gone
    assert not list((logs / "dbrm").iterdir())


def test_conf_wins_over_the_project_default(tmp_path):
    def config(algo: str, conf: str | None) -> str:
        return ZooExperimentManager(argparse.Namespace(), algo, "CartPole-v1", str(tmp_path), config=conf).config

    assert config("dbrm", None) == str(hyperparams_path("dbrm"))
    assert config("pnorm_dbrm", "mine.yml") == "mine.yml"
    # rl-zoo3's own algorithms keep rl-zoo3's files
    assert Path(config("dqn", None)).parent.parent.name == "rl_zoo3"


def test_algorithms_and_search_spaces_are_registered():
    assert ALGOS["dbrm"] is DBRM and ALGOS["pnorm_dbrm"] is PNormDBRM
    assert ALGOS["dsbrm"] is DSBRM and ALGOS["double_dqn"] is DoubleDQN
    assert HYPERPARAMS_SAMPLER["dsbrm"] is sample_dbrm_params
    assert HYPERPARAMS_SAMPLER["dbrm"] is sample_dbrm_params
    assert HYPERPARAMS_SAMPLER["pnorm_dbrm"] is sample_pnorm_dbrm_params


@pytest.mark.parametrize("algo", ["dbrm", "pnorm_dbrm"])
def test_sampled_hyperparams_build_a_model_and_reload_from_the_trial(algo):
    params = {
        "learning_rate": 1e-3,
        "batch_size_pow": 6,
        "net_arch": "medium",
        "activation_fn": "relu",
        "train_freq": 4,
        "exploration_fraction": 0.5,
        "exploration_initial_eps": 1.0,
        "exploration_final_eps": 0.05,
        "subsample_steps": 2,
        "residual_weight": 0.25,
    }
    if algo == "pnorm_dbrm":
        params["p"] = 6.0
    trial = FixedTrial(params)
    hyperparams = HYPERPARAMS_SAMPLER[algo](trial, 0, 1, {})
    assert trial.user_attrs["batch_size"] == 64
    assert {"tau", "target_update_interval", "gamma"}.isdisjoint(hyperparams)
    assert hyperparams["policy_kwargs"] == {"net_arch": [256, 256], "activation_fn": nn.ReLU}
    assert hyperparams["train_freq"] == 4 and hyperparams["gradient_steps"] == 2
    # --trial-id reloads a trial through the converter: the same hyperparameters
    assert HYPERPARAMS_CONVERTER[algo](params) == hyperparams
    model = ALGOS[algo]("MlpPolicy", "CartPole-v1", **hyperparams)
    assert model.batch_size == 64 and model.residual_weight == 0.25 and (algo == "dbrm" or model.p == 6.0)


def test_accepts_simple_annotations():
    assert accepts(float, 1) and not accepts(float, "1e-3") and not accepts(int, True)
    assert accepts(int | tuple[int, str], (4, "step")) and not accepts(int | tuple[int, str], (4, 2))
    assert accepts(float | None, None) and accepts(dict[str, int] | None, {}) and not accepts(dict | None, [])
    assert accepts(type[nn.Module], nn.Tanh) and not accepts(type[nn.Module], int)


def test_hyperparams_path_command(capsys):
    assert main(["hyperparams-path", "dqn"]) == 0
    assert capsys.readouterr().out.strip() == str(HYPERPARAMS_DIR / "dqn.yml")
    assert main(["hyperparams-path"]) == 0
    assert capsys.readouterr().out.strip() == str(HYPERPARAMS_DIR)


def test_usage(capsys):
    assert main(["--help"]) == 0
    assert "hyperparams-path" in capsys.readouterr().out
    assert main([]) == 2
    assert main(["trian"]) == 2
    assert "unknown command 'trian' (did you mean 'train'?)" in capsys.readouterr().err


def test_console_scripts_are_installed_and_run(tmp_path):
    scripts = {
        ep.name: ep for ep in importlib.metadata.entry_points(group="console_scripts") if ep.name.startswith("sb3-dbrm")
    }
    assert {name: ep.value for name, ep in scripts.items()} == {
        "sb3-dbrm": "sb3_dbrm.__main__:main",
        "sb3-dbrm-zoo": "sb3_dbrm.zoo.cli:main",
    }
    assert scripts["sb3-dbrm-zoo"].load() is main
    # the installed script, from a folder outside the repository
    result = subprocess.run(
        [Path(sys.executable).parent / "sb3-dbrm-zoo", "hyperparams-path", "dbrm"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0 and result.stdout.strip() == str(hyperparams_path("dbrm"))


def test_savefig_saves_only_the_figures_the_command_made(trained, monkeypatch):
    # a figure left open by something else in the process (a notebook, an earlier plot) is neither saved nor closed
    pytest.importorskip("seaborn")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    monkeypatch.chdir(trained)
    other = plt.figure("someone else's")
    try:
        assert main(shlex.split("all_plots -a dbrm -e CartPole-v1 -f logs --no-display --savefig figures/only.png")) == 0
        _assert_png(trained / "figures" / "only.png")
        assert not list((trained / "figures").glob("only-*.png"))
        assert plt.fignum_exists(other.number)
    finally:
        plt.close(other)


def test_a_recorded_command_names_paths_relative_to_where_it_ran(tmp_path):
    conf = tmp_path / "sub" / "dbrm.yml"
    outside = tmp_path.parent / "elsewhere.yml"
    args = ["--algo", "dbrm", "-conf", str(conf), "-f", "logs", "--storage", "sqlite:///s.db", "-i", str(outside)]
    portable = portable_args([*args, f"--log-folder={tmp_path / 'logs'}"], cwd=tmp_path)
    expected = ["--algo", "dbrm", "-conf", "sub/dbrm.yml", "-f", "logs", "--storage", "sqlite:///s.db", "-i", str(outside)]
    assert portable == [*expected, "--log-folder=logs"]
