"""
Which implementation did the thesis run? Every claim's verdict under each candidate implementation of "the thesis's
DBRM", side by side, and the rule of ``docs/candidates.md`` (written before the candidates' runs) applied to them.

    python -m sb3_dbrm.reports.candidates [--out results/candidates] [--candidate NAME=DIR ...]

Each candidate is a reproduction's output folder (``reproduce ... --profile P``): its ``claims.csv`` (the verdicts,
decided by that report under the pre-registered analysis of ``docs/statistics.md``) and ``sections.csv`` (which
sections are complete). A claim of a section whose runs are not all done shows how many are; a folder with no report
shows "not run". The table and the fit go to ``OUT/REPORT.md``, ``OUT/candidates.csv`` and ``OUT/fit.csv``.
"""

import argparse
import os
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from sb3_dbrm.reports.claims import NOT_REPRODUCED, REPRODUCED
from sb3_dbrm.reports.double_sampling import NOISE_ON_OTHER_ENVS


@dataclass(frozen=True)
class Candidate:
    """
    One candidate implementation of the thesis's DBRM, and the output folder of its reproduction.

    :param name: its short name (the profile that ran it)
    :param description: what it is, for the table's header
    :param folder: the reproduction's output folder
    """

    name: str
    description: str
    folder: Path


CANDIDATES = (
    Candidate("thesis", "β = 1, the thesis's text settings", Path("results/thesis")),
    Candidate("semigradient", "β = 0, the thesis's text settings", Path("results/semigradient")),
    Candidate("deepq", "β = 1, deepq's settings", Path("results/deepq")),
    Candidate("deepq_semigradient", "β = 0, deepq's settings", Path("results/deepq_semigradient")),
)
# The claims the fit counts: the thesis's own (family "thesis"), and its §4.2 noise claim carried to the envs it did
# not run. Not the chain MDP's: a tabular computation, most likely separate code from the network agents, whose
# verdict follows from β alone (β = 0 on a table is Q-learning's update), so it says nothing of which network code ran.
CHAIN_CLAIM = "DBRM drifts on the chain MDP while Q-learning does not"
CARRIED_CLAIMS = (NOISE_ON_OTHER_ENVS,)
NOT_RUN = "not run"
NOT_TESTED = "not tested"


def fitted_claim(family: str, claim: str) -> bool:
    """Whether the fit counts a claim: the thesis's (not the chain MDP's), or one of :data:`CARRIED_CLAIMS`."""
    return (family == "thesis" and claim != CHAIN_CLAIM) or claim in CARRIED_CLAIMS


def waiting(cell: str) -> bool:
    """Whether a cell of the table waits for runs: "not run", or a section's "N of M runs done"."""
    return cell == NOT_RUN or cell.endswith(" done")


def _read(candidate: Candidate) -> tuple[pd.DataFrame | None, dict[str, str]]:
    claims_path, sections_path = candidate.folder / "claims.csv", candidate.folder / "sections.csv"
    if not claims_path.is_file():
        return None, {}
    claims = pd.read_csv(claims_path, keep_default_na=False)
    progress: dict[str, str] = {}
    if sections_path.is_file():
        sections = pd.read_csv(sections_path, keep_default_na=False)
        progress = dict(zip(sections["section"], sections["progress"], strict=True))
    return claims, progress


def _cell(row: pd.Series) -> str:
    if row["verdict"] == "underpowered":
        return str(row["label"])  # "underpowered at n = N (needs M, ...)"
    return str(row["verdict"])


def arm_free(part: str) -> str:
    """A part's name with the Q-learning arm's ("DQN's", "Double DQN's") written as "Q-learning's"."""
    return part.replace("Double DQN's", "Q-learning's").replace("DQN's", "Q-learning's")


def _verdict_cell(claims: pd.DataFrame | None, progress: dict[str, str], claim: str, part: str, section: str) -> str:
    if claims is None:
        return NOT_RUN
    match = claims[(claims["claim"] == claim) & (claims["part"] == part)]
    if len(match):
        return _cell(match.iloc[0])
    if progress.get(section):
        return progress[section]
    if section in progress:
        return NOT_TESTED
    return NOT_RUN  # the report does not have the section: its experiment was not run into that folder


def candidates_frame(candidates: tuple[Candidate, ...] = CANDIDATES) -> pd.DataFrame:
    """
    One row per claim, and per part of a claim made of several, of the thesis's family and the claims carried from it;
    one column per candidate: its verdict there, how many runs of the claim's section are done, or "not run".

    :param candidates: the candidates, in the table's order (the first's claims come first)
    :return: the table (columns ``section``, ``claim``, ``part``, ``family``, then each candidate's name)
    """
    read = {candidate.name: _read(candidate) for candidate in candidates}
    for claims, _ in read.values():  # a part named after the Q-learning arm is the same part under each arm
        if claims is not None:
            claims["part"] = claims["part"].map(arm_free)
    claims_order: dict[str, dict[str, str]] = {}
    parts: dict[str, list[str]] = {}
    for claims, _ in read.values():
        if claims is None:
            continue
        for row in claims.itertuples(index=False):
            if row.family == "thesis" or row.claim in (*CARRIED_CLAIMS, CHAIN_CLAIM):
                claims_order.setdefault(row.claim, {"section": row.section, "family": row.family})
                if row.part and row.part not in parts.setdefault(row.claim, []):
                    parts[row.claim].append(row.part)
    table = []
    for claim, info in claims_order.items():
        for part in ("", *parts.get(claim, [])):  # each claim, then its parts
            entry = {"section": info["section"], "claim": claim, "part": part, "family": info["family"]}
            for name, (claims, progress) in read.items():
                entry[name] = _verdict_cell(claims, progress, claim, part, info["section"])
            table.append(entry)
    columns = ["section", "claim", "part", "family", *read]
    return pd.DataFrame(table, columns=columns)


def counted(table: pd.DataFrame) -> pd.DataFrame:
    """The rows of :func:`candidates_frame`'s table that the fit counts: whole claims (not parts) of :func:`fitted_claim`."""
    keep = [
        not part and fitted_claim(family, claim)
        for part, family, claim in zip(table["part"], table["family"], table["claim"], strict=True)
    ]
    return table[pd.Series(keep, index=table.index, dtype=bool)]


def fit_frame(table: pd.DataFrame, names: list[str]) -> pd.DataFrame:
    """
    The fit of each candidate (``docs/candidates.md``): over the whole claims the fit counts (not their parts),
    how many it reproduces, does not reproduce, leaves undecided, and has not run yet; the score is reproduced minus
    not reproduced.

    :param table: :func:`candidates_frame`'s
    :param names: the candidates' names (columns of ``table``)
    :return: one row per candidate
    """
    whole = counted(table)
    rows = []
    for name in names:
        cells = whole[name].tolist()
        reproduced = sum(cell == REPRODUCED for cell in cells)
        refuted = sum(cell == NOT_REPRODUCED for cell in cells)
        pending = sum(waiting(cell) for cell in cells)
        rows.append(
            {
                "candidate": name,
                "claims": len(cells),
                "reproduced": reproduced,
                "not_reproduced": refuted,
                "undecided": len(cells) - reproduced - refuted - pending,
                "pending": pending,
                "score": reproduced - refuted,
            }
        )
    return pd.DataFrame(rows)


def separating_claims(table: pd.DataFrame, a: str, b: str) -> list[str]:
    """The claims (whole, counted by the fit) one candidate reproduces and the other does not, either way."""
    whole = counted(table)
    decided = {REPRODUCED, NOT_REPRODUCED}
    return [row.claim for row in whole.itertuples(index=False) if {getattr(row, a), getattr(row, b)} == decided]


def shared_claims(table: pd.DataFrame, names: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """
    The counted claims that every candidate with some claim done has done (none of them waiting for runs): where the
    candidates can be compared before all their runs are done. Not the rule's fit (rule 4 needs every run done).

    :param table: :func:`candidates_frame`'s
    :param names: the candidates' names
    :return: those rows, and the candidates they compare (those with at least one counted claim done)
    """
    whole = counted(table)
    present = [name for name in names if not all(waiting(cell) for cell in whole[name])]
    keep = [not any(waiting(row[name]) for name in present) for _, row in whole.iterrows()]
    return whole[pd.Series(keep, index=whole.index, dtype=bool)], present


def conclusion(fit: pd.DataFrame, table: pd.DataFrame, descriptions: dict[str, str]) -> str:
    """
    The report's conclusion, by the rule of ``docs/candidates.md``, from the fit and the table.

    :param fit: :func:`fit_frame`'s
    :param table: :func:`candidates_frame`'s
    :param descriptions: each candidate's description
    :return: the paragraph
    """
    complete = fit[fit["pending"] == 0].sort_values(["score", "reproduced"], ascending=False)
    waiting = fit[fit["pending"] > 0]
    lines = []
    if complete.empty:
        return "No candidate has all its runs done: no conclusion yet."

    def describe(row: pd.Series) -> str:
        return (
            f"`{row['candidate']}` ({descriptions[row['candidate']]}): {row['reproduced']} of {row['claims']} claims"
            f" reproduced, {row['not_reproduced']} not reproduced, {row['undecided']} undecided (score {row['score']})"
        )

    best = complete.iloc[0]
    ties = complete[(complete["score"] == best["score"]) & (complete["reproduced"] == best["reproduced"])]
    ranked = "; ".join(describe(row) for _, row in complete.iterrows())
    if len(complete) == 1:
        lines.append(
            f"Only `{best['candidate']}` has every run done, so the rule compares no two candidates yet (the counts"
            f" over the claims the candidates share so far are below, apart from the rule): {ranked}."
        )
    elif len(ties) > 1:
        lines.append(f"Among the candidates with every run done, no one fits best: {ranked}.")
    else:
        lines.append(f"Among the candidates with every run done, the best fit is {ranked.split('; ')[0]}.")
        for _, other in complete.iloc[1:].iterrows():
            separated = separating_claims(table, best["candidate"], other["candidate"])
            what = "; ".join(f"“{claim}”" for claim in separated) or "no claim decided both ways"
            lines.append(f"Against {describe(other)}, the claims decided one way under each: {what}.")
    if best["not_reproduced"] > 0:
        lines.append(
            f"{'Even the best fit' if len(complete) > 1 else 'It'} leaves {best['not_reproduced']} of the thesis's claims"
            " not reproduced: no candidate"
            " with every run done fits every claim."
        )
    if not waiting.empty:
        names = ", ".join(
            f"`{name}` ({count} claims waiting for runs)"
            for name, count in zip(waiting["candidate"], waiting["pending"], strict=True)
        )
        lines.append(f"Not yet comparable: {names}; the conclusion may change when their runs are done.")
    lines.append(
        "This is an inference from the pattern of verdicts (which implementation's results look like the thesis's),"
        " not a test of what code the thesis ran."
    )
    return " ".join(lines)


def _shared_markdown(table: pd.DataFrame, names: list[str]) -> list[str]:
    shared, present = shared_claims(table, names)
    if len(present) < 2 or shared.empty:
        return []
    fit = fit_frame(shared, present)
    lines = [
        "### Before every run is done: the claims every candidate with runs has decided or tested",
        "",
        f"Not the rule's fit (rule 4 compares candidates with every run done): the same counts over the {len(shared)}"
        f" counted claims that {', '.join(f'`{name}`' for name in present)} have all done"
        f" ({'; '.join(shared['claim'])}). A report with sections still to run corrects each family over fewer"
        " tests, so its verdicts here can only get stricter when the rest is run.",
        "",
        "| candidate | claims | reproduced | not reproduced | undecided | score |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    columns = ["claims", "reproduced", "not_reproduced", "undecided", "score"]
    lines += [f"| `{row['candidate']}` | " + " | ".join(str(row[c]) for c in columns) + " |" for _, row in fit.iterrows()]
    return [*lines, ""]


def _markdown_table(table: pd.DataFrame, candidates: tuple[Candidate, ...]) -> str:
    names = [candidate.name for candidate in candidates]
    lines = [
        "| claim | "
        + " | ".join(f"`{name}`: {candidate.description}" for name, candidate in zip(names, candidates, strict=True))
        + " |",
        "|---|" + "---|" * len(names),
    ]
    for row in table.itertuples(index=False):
        label = (f"↳ {row.part}" if row.part else row.claim).replace("|", "\\|")
        if not row.part and not fitted_claim(row.family, row.claim):
            label += " (not counted by the fit)"
        cells = [getattr(row, name) for name in names]
        cells = [f"**{cell}**" if cell in (REPRODUCED, NOT_REPRODUCED) else cell for cell in cells]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_candidates_report(out: str | os.PathLike, candidates: tuple[Candidate, ...] = CANDIDATES) -> pd.DataFrame:
    """
    Write ``REPORT.md``, ``candidates.csv`` and ``fit.csv`` to ``out``.

    :param out: the folder
    :param candidates: the candidates
    :return: the fit
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = candidates_frame(candidates)
    names = [candidate.name for candidate in candidates]
    fit = fit_frame(table, names)
    table.to_csv(out / "candidates.csv", index=False)
    fit.to_csv(out / "fit.csv", index=False)
    descriptions = {candidate.name: candidate.description for candidate in candidates}
    folders = ", ".join(f"`{candidate.name}`: `{candidate.folder.as_posix()}`" for candidate in candidates)
    fit_lines = [
        "| candidate | claims | reproduced | not reproduced | undecided | waiting for runs | score |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    counts = ["claims", "reproduced", "not_reproduced", "undecided", "pending", "score"]
    fit_lines += [
        f"| `{row['candidate']}` | " + " | ".join(str(row[column]) for column in counts) + " |" for _, row in fit.iterrows()
    ]
    text = [
        "# Which implementation did the thesis run? The claims under each candidate",
        "",
        "Made by `python -m sb3_dbrm.reports.candidates` from the reproductions' `claims.csv` and `sections.csv`"
        f" ({folders}). The rule that reads this table was written before the candidates' runs: `docs/candidates.md`.",
        "Each column is its own report's verdicts under `docs/statistics.md` (each family Holm-corrected within that"
        ' report). A cell with "runs done" is a section whose runs are not all done yet; "not tested": the report'
        " is complete but has no such claim (a part left out because an arm does not learn at noise 0, say).",
        "",
        "## Conclusion",
        "",
        conclusion(fit, table, descriptions),
        "",
        "## The fit",
        "",
        "Over the whole claims the fit counts (the thesis's, and its §4.2 noise claim carried to the envs it did not"
        " run; not the tabular chain MDP's): score = reproduced − not reproduced.",
        "",
        *fit_lines,
        "",
        *_shared_markdown(table, names),
        "## Every claim, per candidate",
        "",
        _markdown_table(table, candidates),
    ]
    (out / "REPORT.md").write_text("\n".join(text))
    return fit


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm.reports.candidates", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("results/candidates"))
    parser.add_argument(
        "--candidate",
        action="append",
        default=None,
        metavar="NAME=DIR",
        help="a candidate's output folder instead of its default (repeat for several)",
    )
    args = parser.parse_args(argv)
    folders = {candidate.name: candidate for candidate in CANDIDATES}
    for item in args.candidate or ():
        name, _, folder = item.partition("=")
        if name not in folders or not folder:
            parser.error(f"argument --candidate: NAME=DIR with NAME one of {', '.join(folders)}, not {item!r}")
        folders[name] = Candidate(name, folders[name].description, Path(folder))
    fit = write_candidates_report(args.out, tuple(folders.values()))
    print(fit.to_string(index=False))
    print(f"wrote {args.out / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
