"""
The tidy CSV files read back (a reproduction's record, a run's ``results.csv``), checked row by row.

A file is read only if its header has the columns of its schema and every row parses: a row that does not (a field
that is not a number where one is expected, too few or too many fields, an empty key) is a :class:`TableError`
naming the file and the line, and a file of another table (another project's, another of ours) names the columns
it lacks. Our writers end every line with a newline and replace a file atomically, so a last line without one is a
write that was cut short: it is dropped with a :class:`TornLineWarning` naming it, never read as a row.
"""

import csv
import io
import math
import os
import warnings
from pathlib import Path

import pandas as pd

# what each column must hold: "key" a non-empty string, "int" an integer, "float" a number, "float?" a number or empty
Schema = dict[str, str]

RESULTS_SCHEMA: Schema = {
    "sweep": "key",
    "mode": "key",
    "run_id": "key",
    "algo": "key",
    "env": "key",
    "noise_level": "float",
    "seed": "int",
    "timestep": "int",
    "mc_return": "float",
    "ci_low": "float",
    "ci_high": "float",
    "ep_length": "float",
    "n_episodes": "int",
    "loss": "float?",
    "bellman_residual": "float?",
}
RUNS_SCHEMA: Schema = {"sweep": "key", "run_id": "key", "seconds": "float"}
BIAS_SCHEMA: Schema = {"sweep": "key", "run_id": "key", "bias_term": "float", "epsilon_dtmn": "float"}
DRIFT_SCHEMA: Schema = {"restart": "int", "t": "int", "kind": "key", "delta": "float", "seed": "int"}


class TableError(ValueError):
    """A tidy file that cannot be read as its table: the message names the file and the line."""


class TornLineWarning(UserWarning):
    """A file's last line was cut short by an interrupted write, and dropped."""


def _bad_value(value: str, kind: str) -> bool:
    if kind == "key":
        return value == ""
    if kind == "float?" and value == "":
        return False
    try:
        number = float(value)
    except ValueError:
        return True
    return kind == "int" and not (math.isfinite(number) and number.is_integer())


def read_table(path: str | os.PathLike, schema: Schema) -> pd.DataFrame:
    """
    Read a tidy CSV file, refusing what is not a table of ``schema``.

    :param path: the file (missing or empty: an empty frame)
    :param schema: the columns it must have and what each holds (other columns are read as they are)
    :return: its rows
    :raises TableError: a header without the schema's columns, or a row that does not parse
    """
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return pd.DataFrame()
    try:
        text = path.read_text()
    except UnicodeDecodeError as error:
        raise TableError(f"{path}: not a text file ({error}); delete it or restore it from version control") from None
    lines = text.splitlines(keepends=True)
    if not text.endswith("\n"):
        warnings.warn(
            f"{path}, line {len(lines)}: the last line was cut short by an interrupted write and is dropped "
            f"({lines[-1][:60]!r})",
            TornLineWarning,
            stacklevel=2,
        )
        lines = lines[:-1]
        if not lines:
            return pd.DataFrame()
    rows = csv.reader(lines)
    header = next(rows)
    missing = [column for column in schema if column not in header]
    if missing:
        raise TableError(
            f"{path}, line 1: not a table of this kind, it lacks the column(s) {', '.join(missing)} "
            f"(its header: {','.join(header)[:120]}); move it away or restore it from version control"
        )
    where = {column: header.index(column) for column in schema}
    expected = {"key": "a non-empty value", "int": "an integer", "float": "a number", "float?": "a number or empty"}
    for row in rows:
        if len(row) != len(header):
            raise TableError(f"{path}, line {rows.line_num}: {len(row)} fields where the header has {len(header)}")
        for column, kind in schema.items():
            value = row[where[column]]
            if _bad_value(value, kind):
                raise TableError(f"{path}, line {rows.line_num}: `{column}` is {value!r}, not {expected[kind]}")
    return pd.read_csv(io.StringIO("".join(lines)))
