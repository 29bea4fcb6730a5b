"""The examples run end to end (a few hundred steps), so they cannot rot."""

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SHORT = ["--timesteps", "300", "--eval-episodes", "2"]


@pytest.mark.parametrize(
    "script,args",
    [
        ("quickstart.py", SHORT),
        ("dbrm_vs_dqn.py", [*SHORT, "--env", "CartPole-v1"]),
        ("pnorm_dbrm.py", [*SHORT, "--ps", "2", "10"]),
    ],
)
def test_example_runs(script, args, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [script, *args, "--tensorboard-log", str(tmp_path)])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    assert "return" in capsys.readouterr().out
    assert any(tmp_path.rglob("events.out.tfevents.*"))
