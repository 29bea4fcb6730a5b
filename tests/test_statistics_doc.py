"""docs/statistics.md against the code that implements it: its rules, spans, claim kinds and power table."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_dbrm.experiments.profiles import PLANNED_SEEDS, planned_text, profile_spec
from sb3_dbrm.reports import claims, margins, power
from sb3_dbrm.reports.sections import BREAKDOWN, TITLES

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "statistics.md").read_text()


def _between(name: str) -> str:
    start, end = f"<!-- {name}:start -->\n", f"<!-- {name}:end -->"
    return DOC[DOC.index(start) + len(start) : DOC.index(end)]


def _rows(name: str) -> list[list[str]]:
    lines = _between(name).strip().splitlines()[2:]  # past the header and its rule
    return [[cell.strip() for cell in line.strip().strip("|").split(" | ")] for line in lines]


def test_the_rules_table_is_the_codes_constants():
    rules = dict(_rows("rules"))
    assert rules == {
        "date": claims.PLAN_DATE,
        "families": ", ".join(claims.FAMILIES),
        "family-wise α": f"{claims.ALPHA:g}",
        "correction": claims.CORRECTION,
        "primary margin (fraction of the span)": f"{margins.PRIMARY_FRACTION:g}",
        "sensitivity margins (fractions of the span)": ", ".join(f"{f:g}" for f in margins.SENSITIVITY_FRACTIONS),
        "residual fold": f"{claims.RESIDUAL_FOLD:g}",
        "power": f"{power.POWER:g}",
        "fewest runs per group tested": str(claims.MIN_SEEDS),
        "cap, on-policy experiments": str(claims.CAPS["on-policy"]),
        "cap, off-policy experiments": str(claims.CAPS["off-policy"]),
        "random-play episodes per env": str(margins.RANDOM_PLAY_EPISODES),
        "breakdown line": ", ".join(f"{env} {value:g}" for env, value in BREAKDOWN.items()),
    }
    assert f"**The analysis plan of {claims.PLAN_DATE}.**" in DOC and "not pre-registered" in DOC


def test_the_spans_table_is_the_codes_and_the_margins_come_from_it():
    assert _between("spans") == margins.spans_table()
    for env, random_play, best, _, span, *margin_cells in _rows("spans"):
        assert float(span) == pytest.approx(float(best) - float(random_play), abs=0.01)
        for fraction, cell in zip(margins.SENSITIVITY_FRACTIONS, margin_cells, strict=True):
            assert margins.margin(env, fraction) == pytest.approx(fraction * (float(best) - float(random_play)), abs=0.01)
            assert float(cell) == pytest.approx(fraction * float(span), abs=0.01)


def test_random_play_is_the_committed_measurement_and_replays():
    frame = pd.read_csv(ROOT / "results" / "random_play.csv")
    means = frame.groupby("env")["return"].mean()
    assert set(means.index) == set(margins.ENVS)
    for env in margins.ENVS:
        assert margins.RANDOM_PLAY[env] == pytest.approx(round(means[env], 3))
        assert (frame["env"] == env).sum() == margins.RANDOM_PLAY_EPISODES
        # the first episodes again, by the command's own function: the same returns
        first = frame[frame["env"] == env]["return"].to_numpy()[:15]
        assert np.array_equal(margins.random_play_returns(env, episodes=15), first)


def test_the_power_table_is_the_frozen_plan():
    frame = pd.read_csv(ROOT / power.PLAN_CSV)
    assert _between("power-table") == power.power_markdown(frame)
    assert (frame["n"] == 10).all()  # the pilot's
    assert set(frame["family"]) == set(claims.FAMILIES) and (frame["n_required"] >= claims.MIN_SEEDS).all()
    caps = set(claims.CAPS.values())
    assert set(frame["cap"]) == caps


def test_each_claim_has_the_kind_the_doc_gives_it():
    frame = pd.read_csv(ROOT / "results" / "thesis" / "power.csv")
    matched = set()
    for start, family, kind, paired in _rows("claim-kinds"):
        rows = frame[frame["claim"].str.startswith(start)]
        assert len(rows), start
        assert set(rows["family"]) == {family}, start
        kinds = [option.replace(" (log10)", "") for option in kind.split(" or ")]
        for test in rows["test"]:
            assert test.startswith("paired ") == (paired == "yes"), (start, test)
            assert any(test.removeprefix("paired ").startswith(option) for option in kinds), (start, test)
            assert ("log10" in test) == ("(log10)" in kind), (start, test)
        matched |= set(rows.index)
    assert matched == set(frame.index)  # every tested hypothesis of the report is in the doc's table


def test_the_planned_seeds_are_the_plans_runs():
    # each experiment run to the plan has, in every thesis-sized profile, seeds 0 to the most runs its rows plan
    plan = pd.read_csv(ROOT / power.PLAN_CSV)
    verdicts = pd.read_csv(ROOT / "results" / "thesis" / "claims.csv")
    names = verdicts["claim"].where(verdicts["part"].isna(), verdicts["claim"] + ": " + verdicts["part"].fillna(""))
    for experiment, seeds in PLANNED_SEEDS.items():
        claims_of = set(names[verdicts["section"] == TITLES[experiment]])
        rows = plan[plan["claim"].isin(claims_of)]
        assert len(rows), experiment
        planned = max(power.runs_to_plan(row.n_required, row.cap) for row in rows.itertuples())
        assert seeds == list(range(planned)), experiment
        for profile in ("thesis", "semigradient", "deepq", "deepq_semigradient"):
            assert {run.seed for run in profile_spec(experiment, profile).runs} == set(seeds), profile
        assert {run.seed for run in profile_spec(experiment, "quick").runs} == {0, 1, 2}
        assert f"{experiment} ({planned} seeds)" in planned_text("deepq") and not planned_text("quick")


@pytest.mark.parametrize(
    ("n_required", "cap", "expected"), [(12.0, 50, 12), (50.0, 50, 50), (584.0, 50, 50), (np.inf, 20, 20)]
)
def test_runs_to_plan(n_required, cap, expected):
    assert power.runs_to_plan(n_required, cap) == expected
