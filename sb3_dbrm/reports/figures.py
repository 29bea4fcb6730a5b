"""Figures in the thesis's layout: returns on top, losses below, one column per environment."""

import os
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sb3_dbrm.reports.stats import mean_ci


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


def _draw(ax: plt.Axes, frame: pd.DataFrame, x: str, y: str, label: str, color: str | tuple[float, ...]) -> None:
    curve = curve_with_ci(frame.dropna(subset=[y]), x, y)
    if curve.empty:
        return
    ax.plot(curve[x], curve["mean"], label=label, color=color)
    ax.fill_between(curve[x], curve["low"], curve["high"], color=color, alpha=0.25, linewidth=0)


def learning_figure(
    frame: pd.DataFrame,
    path: str | os.PathLike,
    hue: str = "algo",
    envs: Sequence[str] | None = None,
    x: str = "timestep",
    rows: Sequence[tuple[str, str]] = (("mc_return", "MC return"), ("bellman_residual", "L_D(f; f)")),
    log_rows: Sequence[str] = ("bellman_residual", "loss"),
    title: str = "",
) -> None:
    """
    One column per environment, one row per quantity, one line per ``hue`` value: mean over seeds
    with its 95% bootstrap CI as a band (thesis Fig. 4.1 layout).

    :param frame: the tidy results (one row per run and evaluation)
    :param path: the PNG to write
    :param hue: the column whose values get one line each (``algo``, ``noise_level``, ``p``, ...)
    :param envs: the environments, in column order (default: those in ``frame``)
    :param x: the horizontal axis column
    :param rows: ``(column, axis label)`` of each row of panels
    :param log_rows: columns drawn on a log scale
    :param title: the figure's title
    """
    envs = list(envs) if envs is not None else sorted(frame["env"].unique())
    hues = sorted(frame[hue].unique(), key=str)
    colors = plt.get_cmap("tab10")
    fig, axes = plt.subplots(len(rows), len(envs), figsize=(4.2 * len(envs), 3.2 * len(rows)), squeeze=False)
    for col, env in enumerate(envs):
        for row, (column, label) in enumerate(rows):
            ax = axes[row][col]
            for index, value in enumerate(hues):
                subset = frame[(frame["env"] == env) & (frame[hue] == value)]
                _draw(ax, subset, x, column, str(value) if hue in ("algo", "variant") else f"{hue}={value}", colors(index))
            if column in log_rows and (frame[column].dropna() > 0).any():
                ax.set_yscale("log")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(env)
            if row == len(rows) - 1:
                ax.set_xlabel(x)
    axes[0][0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def residual_drift_figure(frame: pd.DataFrame, path: str | os.PathLike, title: str = "") -> None:
    """
    |δ| of each kind (a)–(d) of thesis Appendix B.2 along trajectory time, mean over restarts with its CI.

    :param frame: rows of ``sb3_dbrm.reports.drift.residual_drift`` (columns ``restart, t, kind, delta``),
        optionally with ``seed``
    :param path: the PNG to write
    :param title: the figure's title
    """
    frame = frame.assign(abs_delta=np.abs(frame["delta"]))
    kinds = sorted(frame["kind"].unique())
    fig, axes = plt.subplots(1, len(kinds), figsize=(3.6 * len(kinds), 3.0), squeeze=False, sharey=True)
    for ax, kind in zip(axes[0], kinds, strict=True):
        _draw(ax, frame[frame["kind"] == kind], "t", "abs_delta", f"|δ({kind})|", "tab:blue")
        ax.set_title(f"δ({kind})")
        ax.set_xlabel("time step along the trajectory")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("|δ|")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
