"""The tidy files read back: a torn last line is dropped with a warning, anything else that does not parse stops."""

import warnings
from pathlib import Path

import pandas as pd
import pytest

from sb3_dbrm.experiments.record import RESULTS_FILE, RUNS_FILE, Record
from sb3_dbrm.experiments.reproduce import main as reproduce_main
from sb3_dbrm.experiments.results import write_csv
from sb3_dbrm.experiments.tables import RESULTS_SCHEMA, TableError, TornLineWarning, read_table

ROOT = Path(__file__).resolve().parents[1]


def results_rows(n: int) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "sweep": "onpolicy",
            "mode": "online",
            "run_id": [f"run{i // 2}" for i in range(n)],
            "algo": "dbrm",
            "env": "CartPole-v1",
            "noise_level": 0.0,
            "seed": [i // 2 for i in range(n)],
            "timestep": [1_000 * (i % 2) for i in range(n)],
            "mc_return": [10.0 + i for i in range(n)],
            "ci_low": 9.0,
            "ci_high": 11.0,
            "ep_length": 10.0,
            "n_episodes": 100,
            "loss": [float("nan") if i % 2 == 0 else 0.5 for i in range(n)],
            "bellman_residual": [float("nan") if i % 2 == 0 else 0.25 for i in range(n)],
        }
    )


def test_a_torn_last_line_is_dropped_with_a_warning_naming_it(tmp_path: Path) -> None:
    write_csv(results_rows(4), tmp_path / RESULTS_FILE)
    runs = pd.DataFrame({"sweep": ["onpolicy"] * 2, "run_id": ["run0", "run1"], "seconds": [1.5, 2.5]})
    write_csv(runs, tmp_path / RUNS_FILE)
    complete = (tmp_path / RESULTS_FILE).read_text()
    # a run killed while appending its row: a whole row and then part of another, whose mc_return parses
    torn = complete + complete.splitlines()[-1] + "\n" + "onpolicy,online,run9,dbrm,CartPole-v1,0.0,9,0,12.3"
    (tmp_path / RESULTS_FILE).write_text(torn)
    with pytest.warns(TornLineWarning, match=rf"{RESULTS_FILE}, line 7: the last line was cut short") as caught:
        record = Record.read(tmp_path)
    assert len(caught) == 1
    assert len(record.results) == 5 and "run9" not in set(record.results["run_id"])
    assert record.seconds == {("onpolicy", "run0"): 1.5, ("onpolicy", "run1"): 2.5}


SHORT_ROW = "onpolicy,online,run5,dbrm,CartPole-v1,0.0,5,1000,not-a-number"


def damaged(lines: list[str], damage: str) -> list[str]:
    """The lines of a results.csv (a header, 4 rows) with one damage."""
    if damage == "short row":
        return [*lines[:2], SHORT_ROW, *lines[2:]]
    if damage == "text for a number":
        return [*lines[:2], lines[2].replace(",11.0,", ",eleven,", 1), *lines[3:]]
    if damage == "fraction for an integer":
        return [*lines[:4], lines[4].replace(",1000,", ",1000.5,", 1)]
    if damage == "empty key":
        return [*lines[:2], lines[2].replace("run0", "", 1), *lines[3:]]
    return ["step,tag,value", "1,train/loss,0.5"]  # another table


@pytest.mark.parametrize(
    "damage, match",
    [
        ("short row", "line 3: 9 fields"),
        ("text for a number", "line 3: `mc_return` is 'eleven', not a number"),
        ("fraction for an integer", "line 5: `timestep` is '1000.5', not an integer"),
        ("empty key", "line 3: `run_id` is '', not a non-empty value"),
        ("another table", "line 1: not a table of this kind, it lacks the column"),
    ],
)
def test_a_row_that_does_not_parse_is_an_error_naming_the_file_and_line(damage: str, match: str, tmp_path: Path) -> None:
    write_csv(results_rows(4), tmp_path / RESULTS_FILE)
    lines = (tmp_path / RESULTS_FILE).read_text().splitlines()
    (tmp_path / RESULTS_FILE).write_text("\n".join(damaged(lines, damage)) + "\n")
    with pytest.raises(TableError, match=match) as raised:
        Record.read(tmp_path)
    assert str(tmp_path / RESULTS_FILE) in str(raised.value) and "\n" not in str(raised.value)


def test_report_only_refuses_a_foreign_runs_file_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / RUNS_FILE).write_text("name,duration\nalpha,3\n")
    assert reproduce_main(["onpolicy", "--report-only", "--out", str(tmp_path), "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("error: ") and str(tmp_path / RUNS_FILE) in error and "\n" not in error


def test_the_committed_records_read_cleanly() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error", TornLineWarning)
        for profile in ("thesis", "quick"):
            assert not Record.read(ROOT / "results" / profile).results.empty
    assert len(read_table(ROOT / "results" / "quick" / "noise" / RESULTS_FILE, RESULTS_SCHEMA))
