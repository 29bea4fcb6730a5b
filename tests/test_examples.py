"""The examples run end to end (a few hundred steps), so they cannot rot."""

import re
import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SHORT = ["--timesteps", "300", "--eval-episodes", "2"]


@pytest.mark.parametrize(
    "script,args,lines",
    [
        ("quickstart.py", [*SHORT, "--env", "CartPole-v1"], [r"DBRM on CartPole-v1 after 300 steps: greedy return"]),
        ("dbrm_vs_dqn.py", [*SHORT, "--env", "CartPole-v1"], [r"DBRM on CartPole-v1: return", r" DQN on CartPole-v1: return"]),
        ("pnorm_dbrm.py", [*SHORT, "--ps", "2", "10"], [r"p = 2: return", r"p = 10: return"]),
        ("fleet.py", [*SHORT, "--seeds", "2"], [r"DBRM_seed0 on CartPole-v1 after 300 steps: return", r"DBRM_seed1 on .*"]),
    ],
)
def test_example_runs(script, args, lines, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [script, *args, "--tensorboard-log", str(tmp_path)])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    out = capsys.readouterr().out
    # one evaluation per model, each a CartPole return (an episode lasts 8 to 500 steps)
    for line in lines:
        match = re.search(rf"^{line} (\d+\.\d) ± (\d+\.\d)", out, re.MULTILINE)
        assert match, f"{line!r} not in {out!r}"
        assert 8.0 <= float(match[1]) <= 500.0
    # and one TensorBoard run per model
    runs = {path.parent for path in tmp_path.rglob("events.out.tfevents.*")}
    assert len(runs) == len(lines)
