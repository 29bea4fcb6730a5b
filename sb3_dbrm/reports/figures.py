"""
Figures in the thesis's layout: returns on top, losses below, one column per environment.

What a reader needs from them is said on them: the legend in the order of its values (p = 2, 6, 10), returns on each
env's whole range (:data:`RETURN_RANGES`; a panel whose data leave it says so), every seed as a faint line under the
mean where a mean can hide a split into learners and non-learners, and quantities that differ in definition from
one line to the next (each p's own objective) each divided by its first value rather than drawn as if comparable.
"""

import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sb3_dbrm.reports.stats import mean_ci

# The return of an episode under the evaluation protocol (the envs' own time limits: 500, 500 and 200 steps)
RETURN_RANGES = {"CartPole-v1": (0.0, 500.0), "Acrobot-v1": (-500.0, 0.0), "MountainCar-v0": (-200.0, 0.0)}
# the most lines whose legend goes inside the first panel
LEGEND_INSIDE = 5


def curve_with_ci(frame: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """
    Mean over seeds of ``y`` at each ``x`` with its 95% bootstrap CI.

    :param frame: one row per (seed, x)
    :param x: the column of the horizontal axis
    :param y: the column to average over seeds
    :return: columns ``x``, ``mean``, ``low``, ``high``, ``n``
    """
    rows = []
    for value, group in frame.groupby(x, sort=True):
        interval = mean_ci(group[y].to_numpy())
        rows.append({x: value, "mean": interval.mean, "low": interval.low, "high": interval.high, "n": interval.n})
    return pd.DataFrame(rows, columns=[x, "mean", "low", "high", "n"])


def hue_order(values: Sequence[object]) -> list[object]:
    """The values of a legend in their order: numbers by value (2, 6, 10, not 10, 2, 6), the rest as text."""
    unique = list(dict.fromkeys(values))
    if all(isinstance(value, int | float | np.integer | np.floating) for value in unique):
        return sorted(unique, key=float)  # type: ignore[arg-type]
    return sorted(unique, key=str)


def hue_label(hue: str, value: object) -> str:
    """A legend entry: the value itself for names, ``hue=value`` for numbers (``p=2``, not ``p=2.0``)."""
    if hue in ("algo", "variant"):
        return str(value)
    return f"{hue}={value:g}" if isinstance(value, int | float | np.integer | np.floating) else f"{hue}={value}"


def _run_key(frame: pd.DataFrame) -> list[str]:
    return [column for column in ("sweep", "run_id") if column in frame.columns] or ["seed"]


def _normalized(frame: pd.DataFrame, column: str, x: str) -> pd.DataFrame:
    # each run's values over its first logged one: a line's shape, whatever its objective's scale
    ordered = frame.dropna(subset=[column]).sort_values(x)
    first = ordered.groupby(_run_key(ordered))[column].transform("first")
    return ordered.assign(**{column: ordered[column] / first})


def _draw(
    ax: plt.Axes, frame: pd.DataFrame, x: str, y: str, label: str, color: str | tuple[float, ...], per_seed: bool
) -> None:
    data = frame.dropna(subset=[y])
    curve = curve_with_ci(data, x, y)
    if curve.empty:
        return
    if per_seed:
        for _, run in data.groupby(_run_key(data)):
            run = run.sort_values(x)
            ax.plot(run[x], run[y], color=color, alpha=0.3, linewidth=0.6)
    ax.plot(curve[x], curve["mean"], label=label, color=color, linewidth=1.8)
    ax.fill_between(curve[x], curve["low"], curve["high"], color=color, alpha=0.25, linewidth=0)


def whole_range(ax: plt.Axes, frame: pd.DataFrame, column: str, bounds: tuple[float, float]) -> None:
    """
    Scale a panel's vertical axis to an env's whole range of returns, widened, and said so, where the data leave it.

    :param ax: the panel
    :param frame: the data it shows
    :param column: their column
    :param bounds: the range
    """
    low, high = bounds
    values = frame[column].dropna()
    outside = len(values) and (values.min() < low or values.max() > high)
    if outside:
        low, high = min(low, values.min()), max(high, values.max())
    pad = 0.03 * (high - low)
    ax.set_ylim(low - pad, high + pad)
    if outside:
        ax.text(0.02, 0.02, "data beyond the env's range", transform=ax.transAxes, fontsize="x-small")


def learning_figure(
    frame: pd.DataFrame,
    path: str | os.PathLike,
    hue: str = "algo",
    envs: Sequence[str] | None = None,
    x: str = "timestep",
    rows: Sequence[tuple[str, str]] = (("mc_return", "MC return"), ("bellman_residual", "L_D(f; f)")),
    log_rows: Sequence[str] = ("bellman_residual", "loss"),
    title: str = "",
    per_seed: Sequence[str] = ("mc_return",),
    normalized_rows: Sequence[str] = (),
    ranges: Mapping[str, tuple[float, float]] | None = None,
    xlabel: str | None = None,
) -> None:
    """
    One column per environment, one row per quantity, one line per ``hue`` value: mean over seeds
    with its 95% bootstrap CI as a band (thesis Fig. 4.1 layout).

    :param frame: the tidy results (one row per run and evaluation)
    :param path: the PNG to write
    :param hue: the column whose values get one line each (``algo``, ``noise_level``, ``p``, ...), in
        :func:`hue_order`
    :param envs: the environments, in column order (default: those in ``frame``)
    :param x: the horizontal axis column
    :param rows: ``(column, axis label)`` of each row of panels
    :param log_rows: columns drawn on a log scale
    :param title: the figure's title
    :param per_seed: columns whose every run is drawn too, faint, under the mean
    :param normalized_rows: columns drawn divided by each run's first logged value (lines whose quantity differs
        in definition, e.g. each p's own objective), the axis label saying so
    :param ranges: per column of panels (an env, or what ``envs`` names), the range of the return row (default:
        :data:`RETURN_RANGES` by env); a column without one is scaled to its data
    :param xlabel: the horizontal axis's label (default: ``x``)
    """
    envs = list(envs) if envs is not None else sorted(frame["env"].unique())
    ranges = RETURN_RANGES if ranges is None else ranges
    hues = hue_order(list(frame[hue].unique()))
    colors = plt.get_cmap("tab10")
    fig, axes = plt.subplots(len(rows), len(envs), figsize=(4.2 * len(envs), 3.2 * len(rows)), squeeze=False)
    for col, env in enumerate(envs):
        for row, (column, label) in enumerate(rows):
            ax = axes[row][col]
            panel = frame[frame["env"] == env]
            if column in normalized_rows:
                panel = _normalized(panel, column, x)
                label = f"{label} / its first value"
            for index, value in enumerate(hues):
                subset = panel[panel[hue] == value]
                _draw(ax, subset, x, column, hue_label(hue, value), colors(index % 10), column in per_seed)
            if column in log_rows and (panel[column].dropna() > 0).any():
                ax.set_yscale("log")
            if column == "mc_return" and env in ranges:
                whole_range(ax, panel, column, ranges[env])
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(env)
            if row == len(rows) - 1:
                ax.set_xlabel(xlabel or x)
    bottom = 0.0
    if len(hues) > LEGEND_INSIDE:  # many lines: the legend below the panels, where it hides no data
        handles, labels = axes[0][0].get_legend_handles_labels()
        columns = min(3, len(hues))
        fig.legend(handles, labels, loc="lower center", ncol=columns, fontsize="small", frameon=False)
        bottom = 0.035 * -(-len(hues) // columns) * 3 / len(rows)
    else:
        axes[0][0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def residual_drift_figure(frame: pd.DataFrame, path: str | os.PathLike, title: str = "") -> None:
    """
    |δ| of each kind (a)–(d) of thesis Appendix B.2 along trajectory time, mean over restarts with its CI; the four
    kinds share one axis (they are the same quantity, of different agents and policies).

    :param frame: rows of ``sb3_dbrm.reports.drift.residual_drift`` (columns ``restart, t, kind, delta``),
        optionally with ``seed``
    :param path: the PNG to write
    :param title: the figure's title
    """
    frame = frame.assign(abs_delta=np.abs(frame["delta"]))
    kinds = sorted(frame["kind"].unique())
    fig, axes = plt.subplots(1, len(kinds), figsize=(3.6 * len(kinds), 3.0), squeeze=False, sharey=True)
    for ax, kind in zip(axes[0], kinds, strict=True):
        _draw(ax, frame[frame["kind"] == kind], "t", "abs_delta", f"|δ({kind})|", "tab:blue", per_seed=False)
        ax.set_title(f"δ({kind})")
        ax.set_xlabel("time step along the trajectory")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("|δ| (log scale)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
