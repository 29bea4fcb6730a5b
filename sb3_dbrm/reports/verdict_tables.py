"""
The report's tables of verdicts: the claims (raw and Holm-adjusted p-values, the test, the margin, n and the n the power
rule asks for), each claim's evidence, the verdicts at other margins (the sensitivity table) and the power table.
"""

import json
from collections.abc import Sequence

import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import Claim, Hypothesis, Verdict, decide
from sb3_dbrm.reports.margins import PRIMARY_FRACTION, SENSITIVITY_FRACTIONS

Item = Claim | Hypothesis | Verdict


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _p(value: float) -> str:
    return "—" if np.isnan(value) else f"{value:.2g}"


def _needed(verdict: Verdict) -> str:
    if np.isnan(verdict.n_required):
        return "—"
    needed = "> 10⁶" if not np.isfinite(verdict.n_required) else f"{verdict.n_required:.0f}"
    return needed + (f" (cap {verdict.cap})" if verdict.n_required > verdict.cap else "")


def _row(verdict: Verdict, name: str) -> str:
    if not verdict.test or verdict.parts:  # decided without a test, or a claim of several parts (its rows follow)
        family = verdict.family or "— (exact)"
        test = verdict.test or "exact computation"
        cells = [name, family, test, "", "", _needed(verdict) if verdict.parts else "", "", "", f"**{verdict.label}**"]
    else:
        cells = [
            name,
            verdict.family,
            verdict.test,
            f"{verdict.margin:.3g}",
            ", ".join(map(str, verdict.n)),
            _needed(verdict),
            f"{_p(verdict.p_raw[0])} / {_p(verdict.p_raw[1])}",
            f"{_p(verdict.p_adjusted[0])} / {_p(verdict.p_adjusted[1])}",
            f"**{verdict.label}**",
        ]
    return "| " + " | ".join(_cell(cell) for cell in cells) + " |"


def claims_markdown(verdicts: Sequence[Verdict]) -> str:
    """
    The claims' table: a row per claim, then a row per part of a claim made of several.

    :param verdicts: the decided claims
    :return: the Markdown
    """
    lines = [
        "| claim | family | test | margin | n | n for 80% power | p: claim / refutation | Holm: claim / refutation |"
        " verdict |",
        "|---|---|---|---:|---|---:|---|---|---|",
    ]
    for verdict in verdicts:
        lines.append(_row(verdict, verdict.claim))
        lines += [_row(part, f"↳ {part.claim}") for part in verdict.parts]
    return "\n".join(lines) + "\n"


def evidence_markdown(verdicts: Sequence[Verdict]) -> str:
    """
    Each claim's rule and evidence, one item per claim.

    :param verdicts: the decided claims
    :return: the Markdown
    """
    return "".join(f"- **{verdict.claim}** ({verdict.rule}): {verdict.evidence}\n" for verdict in verdicts)


def sensitivity_markdown(items: Sequence[Item], fractions: Sequence[float] = SENSITIVITY_FRACTIONS) -> str:
    """
    Every claim's verdict with every margin at each fraction of its env's span (each family corrected anew at each),
    and whether it moves.

    :param items: the claims, undecided
    :param fractions: the fractions of the span
    :return: the Markdown
    """
    by_fraction = [decide(items, fraction) for fraction in fractions]
    moves = [len({verdicts[index].verdict for verdicts in by_fraction}) > 1 for index in range(len(items))]
    primary = " (primary)"
    header = " | ".join(f"{fraction:.1%}" + (primary if fraction == PRIMARY_FRACTION else "") for fraction in fractions)
    lines = [
        f"{len(items) - sum(moves)} of {len(items)} claims keep their verdict with every margin at "
        + ", ".join(f"{fraction:.1%}" for fraction in fractions)
        + " of its env's span (the margins per env: docs/statistics.md); the n each needs moves with the margin.",
        "",
        f"| claim | {header} | moves |",
        "|---|" + "---|" * len(fractions) + "---|",
    ]
    for index, moved in enumerate(moves):
        cells = " | ".join(_cell(verdicts[index].label) for verdicts in by_fraction)
        lines.append(f"| {_cell(by_fraction[0][index].claim)} | {cells} | {'**yes**' if moved else 'no'} |")
    return "\n".join(lines) + "\n"


CLAIM_COLUMNS = [
    "section", "claim", "part", "family", "test", "verdict", "label", "margin", "n", "n_required", "cap",
    "p_claim", "p_refutation", "p_claim_holm", "p_refutation_holm", "groups",
]  # fmt: skip


def claims_frame(verdicts: Sequence[Verdict], sections: Sequence[str] = ()) -> pd.DataFrame:
    """
    The verdicts as a table (``claims.csv``, which the README and docs quote): a row per claim, then one per part
    of a claim made of several (``part`` its name), with the tests' p-values and each group's mean [95% CI] (JSON:
    ``[[name, mean, low, high], ...]``).

    :param verdicts: the decided claims
    :param sections: each claim's section, in the same order (empty: none)
    :return: the table
    """
    rows = []
    for index, verdict in enumerate(verdicts):
        for part in (verdict, *verdict.parts):
            rows.append(
                {
                    "section": sections[index] if sections else "",
                    "claim": verdict.claim,
                    "part": "" if part is verdict else part.claim,
                    "family": part.family,
                    "test": part.test,
                    "verdict": part.verdict,
                    "label": part.label,
                    "margin": part.margin,
                    "n": ", ".join(map(str, part.n)),
                    "n_required": part.n_required,
                    "cap": part.cap,
                    "p_claim": part.p_raw[0],
                    "p_refutation": part.p_raw[1],
                    "p_claim_holm": part.p_adjusted[0],
                    "p_refutation_holm": part.p_adjusted[1],
                    "groups": json.dumps(
                        [[name, round(mean, 4), round(low, 4), round(high, 4)] for name, mean, low, high in part.groups]
                    ),
                }
            )
    return pd.DataFrame(rows, columns=CLAIM_COLUMNS)


POWER_COLUMNS = ["family", "claim", "test", "margin", "n", "pilot_sd", "planning_alpha", "n_required", "cap"]


def power_frame(verdicts: Sequence[Verdict]) -> pd.DataFrame:
    """
    The power table: one row per tested hypothesis, with its pilot n and SD, the planning level, the n for 80%
    power at its margin, its cap.

    :param verdicts: the claims' verdicts (of :func:`decide`)
    :return: the table (``power.csv``)
    """
    rows = []
    pairs = [(whole, part) for whole in verdicts for part in (whole.parts or (whole,))]
    for whole, part in pairs:
        if np.isnan(part.n_required):
            continue
        claim = part.claim if part is whole else f"{whole.claim}: {part.claim}"
        rows.append(
            {
                "family": part.family,
                "claim": claim,
                "test": part.test,
                "margin": part.margin,
                "n": min(part.n),
                "pilot_sd": part.pilot_sd,
                "planning_alpha": part.planning_alpha,
                "n_required": part.n_required,
                "cap": part.cap,
            }
        )
    return pd.DataFrame(rows, columns=POWER_COLUMNS)
