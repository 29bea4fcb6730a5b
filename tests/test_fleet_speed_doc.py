"""docs/fleet.md's speed table is the one ``benchmarks/fleet.py --out results/fleet`` measured (results/fleet/speed.csv)."""

import csv
from pathlib import Path

from sb3_dbrm.experiments.speed import speed_table_lines

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- fleet-speed:start -->\n", "<!-- fleet-speed:end -->"


def test_the_docs_speed_table_is_the_committed_measurement() -> None:
    with open(ROOT / "results" / "fleet" / "speed.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert {row["contender"] for row in rows} >= {"fleet_dbrm", "sb3_dbrm"}
    docs = (ROOT / "docs" / "fleet.md").read_text()
    table = docs[docs.index(START) + len(START) : docs.index(END)].strip().splitlines()
    assert table == speed_table_lines(rows)


def test_the_table_shows_each_ratio_of_its_row() -> None:
    row = dict(mode="online", env="CartPole-v1", contender="fleet_dbrm", baseline="sb3_dqn", baseline_rate="500.0")
    rows = [{**row, "k": "8", "rate": "4000.0", "ratio": "8.0"}, {**row, "k": "32", "rate": "12500.0", "ratio": "25.0"}]
    assert speed_table_lines(rows)[2] == "| online | CartPole-v1 | sb3_dqn (500/s) | 4000 (8.0×) | 12500 (25.0×) |"
