"""
The package as a user gets it: a wheel built from the repository, installed without extras into an empty virtual
environment, run from a folder outside the repository (the YAML and the specs come from the installed package), and
the quick start run from a copy of its script.

Minutes (the dependencies are downloaded and installed anew): not in the default run (``addopts``), but
``make test-install``, a step of its own in ``.ci/run``.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(command: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([str(part) for part in command], cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.install
def test_wheel_without_extras_runs_the_zoo_and_names_the_missing_extras(tmp_path):
    dist, env, outside = tmp_path / "dist", tmp_path / "env", tmp_path / "outside"
    outside.mkdir()
    built = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", dist, REPO], tmp_path)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = dist.glob("sb3_dbrm-*.whl")
    assert _run([sys.executable, "-m", "venv", env], tmp_path).returncode == 0
    python = env / "bin" / "python"
    installed = _run([python, "-m", "pip", "install", "-q", "--no-compile", wheel], tmp_path, timeout=1_500)
    assert installed.returncode == 0, installed.stderr[-3000:]

    # the design's command, from a plain install: rl-zoo3 and its needs are core dependencies
    zoo_train = "train --algo dbrm --env CartPole-v1 -n 300 --eval-freq -1 -params learning_starts:100 --num-threads 1"
    train = _run([python, "-m", "sb3_dbrm.zoo", *zoo_train.split(" ")], outside)
    assert train.returncode == 0, train.stdout[-2000:] + train.stderr[-2000:]
    site = _run([python, "-c", "import sb3_dbrm, os; print(os.path.dirname(sb3_dbrm.__file__))"], outside).stdout.strip()
    assert f"Loading hyperparameters from: {site}/hyperparams/dbrm.yml" in train.stdout
    assert (outside / "logs" / "dbrm" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()
    assert (
        _run([env / "bin" / "sb3-dbrm-zoo", "hyperparams-path", "dqn"], outside).stdout.strip()
        == f"{site}/hyperparams/dqn.yml"
    )
    shipped = {path.name for path in (REPO / "sb3_dbrm" / "experiments" / "specs").glob("*.yml")}
    assert {path.name for path in Path(site, "experiments", "specs").glob("*.yml")} == shipped and shipped
    check = _run([python, "-m", "sb3_dbrm", "check-determinism", "CartPole-v1", "--n-states", "5"], outside)
    assert check.returncode == 0 and "fraction_stochastic       0.0000" in check.stdout

    # what needs an extra says which, in one line, before anything is written
    spec = Path(site, "experiments", "specs", "onpolicy.yml")
    for command, extra in (
        ([python, "-m", "sb3_dbrm", "run", spec, "--out", "results"], "experiments"),
        ([python, "-m", "sb3_dbrm", "reproduce", "chain", "--out", "report"], "experiments"),
        (
            [
                env / "bin" / "sb3-dbrm-zoo",
                "plot_train",
                "-a",
                "dbrm",
                "-e",
                "CartPole-v1",
                "-f",
                "logs",
                "--savefig",
                "x.png",
            ],
            "zoo",
        ),
    ):
        result = _run(command, outside)
        assert result.returncode == 2, result.stderr[-2000:]
        (line,) = result.stderr.strip().splitlines()
        assert f"from the {extra!r} extra: pip install 'sb3-dbrm[{extra}]'" in line
    assert sorted(path.name for path in outside.iterdir()) == ["logs"]

    # the quick start, as a user runs it from a copy of the script: the package from the wheel, no source tree
    quick = tmp_path / "quick"
    quick.mkdir()
    shutil.copy(REPO / "examples" / "quickstart.py", quick)
    started = _run([python, "quickstart.py", "--env", "CartPole-v1", "--timesteps", "1500", "--eval-episodes", "2"], quick)
    assert started.returncode == 0, started.stdout[-2000:] + started.stderr[-2000:]
    assert "DBRM on CartPole-v1 after 1500 steps: greedy return" in started.stdout
    assert any((quick / "runs").glob("DBRM_*/events.out.tfevents.*"))
    where = _run([python, "-c", "import sb3_dbrm; print(sb3_dbrm.__file__)"], quick).stdout
    assert str(env) in where and str(REPO) not in where
