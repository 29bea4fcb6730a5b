"""The README's and docs' numbers from results/: each quoted block is what the committed results give."""

import re
from pathlib import Path

import pandas as pd
import pytest

from sb3_dbrm.reports import quoted

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _at_the_root(monkeypatch):
    monkeypatch.chdir(ROOT)  # the blocks read results/ relative to the repository's root, as the command does


@pytest.mark.parametrize("path", quoted.FILES, ids=str)
def test_every_quoted_block_is_what_the_committed_results_give(path):
    text = (ROOT / path).read_text()
    blocks = quoted.blocks_of(text)
    assert blocks, f"{path} quotes nothing"
    for name, body in blocks.items():
        assert body == quoted.BLOCKS[name](), f"{path}: block {name} differs: run python -m sb3_dbrm.reports.quoted --write"


def test_every_block_is_quoted_somewhere():
    names = {name for path in quoted.FILES for name in quoted.blocks_of((ROOT / path).read_text())}
    assert names == set(quoted.BLOCKS)


def test_the_readme_quotes_no_decimal_number_by_hand():
    # outside the generated blocks, the defaults table (tests/test_defaults.py holds it) and code, the README's decimal
    # numbers are settings and versions, never results
    text = quoted.BLOCK.sub("", (ROOT / "README.md").read_text())
    text = re.sub(r"<!-- defaults-table:start -->.*?<!-- defaults-table:end -->", "", text, flags=re.DOTALL)
    text = re.sub(r"```.*?```|`[^`]*`|\]\([^)]*\)", "", text, flags=re.DOTALL)
    decimals = set(re.findall(r"(?<![\w.])-?\d+\.\d+", text))
    assert decimals <= {"0.02", "0.1", "3.10", "4.1", "3.1"}, decimals


def test_the_readme_claims_are_the_reports_thesis_and_our_claims():
    claims = pd.read_csv(ROOT / "results" / "thesis" / "claims.csv")
    top = claims[claims["part"].isna() & claims["family"].fillna("thesis").isin(["thesis", "ours"])]
    table = quoted.blocks_of((ROOT / "README.md").read_text())["thesis-claims"]
    rows = table.splitlines()[2:]
    assert len(rows) == len(top) and all(f"**{label}**" in row for row, label in zip(rows, top["label"], strict=True))


def test_an_edited_number_fails():
    # the check is real: a block with one number changed by hand is not what the results give
    body = quoted.BLOCKS["offline-table"]()
    edited = body.replace("-68.7", "-60.7", 1)
    assert edited != body
    text = f"<!-- quoted:offline-table:start -->\n{edited}<!-- quoted:offline-table:end -->\n"
    assert quoted.blocks_of(text)["offline-table"] != quoted.BLOCKS["offline-table"]()
    assert quoted.refresh(text) == f"<!-- quoted:offline-table:start -->\n{body}<!-- quoted:offline-table:end -->\n"
