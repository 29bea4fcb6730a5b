"""The chain MDP experiment (thesis Fig. 4.4): Q-tables of DBRM and Q-learning on non-exploratory data."""

import os
from dataclasses import dataclass
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sb3_dbrm.envs.chain import (
    GAMMA,
    LEARNING_RATE,
    RIGHT,
    initial_q_table,
    non_exploratory_dataset,
    tabular_updates,
    true_q_table,
)
from sb3_dbrm.reports.claims import INCONCLUSIVE, NOT_REPRODUCED, REPRODUCED, Verdict

METHODS: dict[Literal["dbrm", "q_learning"], str] = {"dbrm": "DBRM", "q_learning": "Q-learning"}
ACTION_NAMES = ("L", "R")


@dataclass(frozen=True)
class ChainResult:
    """
    The tables of both methods after each update, the true Q*, and the settings that made them.

    :param tables: method -> its table after each update, shape ``(n_iters + 1, n_states, 2)``
    :param true_q: Q* of the chain
    :param lr: the updates' learning rate
    :param gamma: the discount factor
    :param residual_weight: DBRM's β
    """

    tables: dict[str, np.ndarray]
    true_q: np.ndarray
    lr: float = LEARNING_RATE
    gamma: float = GAMMA
    residual_weight: float = 1.0

    @property
    def n_iters(self) -> int:
        """The full-batch updates made."""
        return self.tables["dbrm"].shape[0] - 1

    def describe(self) -> str:
        """The settings, as the report states them."""
        text = f"tabular, {self.n_iters} full-batch updates, learning rate {self.lr:g}, γ {self.gamma:g}"
        return text + ("" if self.residual_weight == 1.0 else f", DBRM's residual weight β = {self.residual_weight:g}")

    def greedy(self, method: str, iteration: int = -1) -> str:
        """The greedy policy of a table as a string of actions, one letter per state."""
        return "".join(ACTION_NAMES[a] for a in self.tables[method][iteration].argmax(axis=1))

    def right_error(self, method: str, iteration: int = -1) -> float:
        """Largest |Q(s, R) - Q*(s, R)| over states: the error on the actions the data cover."""
        return float(np.abs(self.tables[method][iteration][:, RIGHT] - self.true_q[:, RIGHT]).max())


def run_chain(n_iters: int = 60, lr: float = LEARNING_RATE, gamma: float = GAMMA, residual_weight: float = 1.0) -> ChainResult:
    """
    Both methods from the same initial table on the same R-only dataset.

    :param n_iters: full-batch updates
    :param lr: learning rate (the thesis: 0.25)
    :param gamma: discount factor
    :param residual_weight: DBRM's β (1: the thesis's DBRM; 0: its semi-gradient candidate, Q-learning's update)
    :return: the tables
    """
    dataset, q0 = non_exploratory_dataset(), initial_q_table()
    tables: dict[str, np.ndarray] = {
        method: tabular_updates(q0, dataset, lr, gamma, n_iters, method=method, residual_weight=residual_weight)
        for method in METHODS
    }
    return ChainResult(tables, true_q_table(gamma), lr, gamma, residual_weight)


def chain_verdict(result: ChainResult, tolerance: float = 1e-2) -> Verdict:
    """
    "DBRM drifts on the chain MDP while Q-learning does not": reproduced when, after the last update,
    Q-learning's greedy policy is R everywhere with its Q(·, R) within ``tolerance`` of Q*, while DBRM's
    greedy policy takes L somewhere or its Q(·, R) is off by more than ``tolerance``.
    """
    optimal = "R" * result.true_q.shape[0]
    q_ok = result.greedy("q_learning") == optimal and result.right_error("q_learning") < tolerance
    dbrm_drifts = result.greedy("dbrm") != optimal or result.right_error("dbrm") >= tolerance
    verdict = REPRODUCED if q_ok and dbrm_drifts else NOT_REPRODUCED if not dbrm_drifts else INCONCLUSIVE
    evidence = (
        f"final greedy policy: DBRM {result.greedy('dbrm')}, Q-learning {result.greedy('q_learning')} "
        f"(optimal {optimal}); max |Q(s,R) - Q*(s,R)|: DBRM {result.right_error('dbrm'):.3f}, "
        f"Q-learning {result.right_error('q_learning'):.2g}"
    )
    rule = f"Q-learning greedy-optimal with Q(·,R) within {tolerance:g} of Q*, DBRM not"
    return Verdict("DBRM drifts on the chain MDP while Q-learning does not", rule, verdict, evidence)


def chain_tables_markdown(result: ChainResult, iterations: tuple[int, ...] = (0, 1, 2, 5, -1)) -> str:
    """The Q-tables of both methods at the given iterations, as Markdown."""
    n_iters = result.n_iters
    lines = []
    for method, name in METHODS.items():
        lines.append(f"**{name}**\n")
        header = "| iteration | " + " | ".join(f"s{i} L / R" for i in range(result.true_q.shape[0])) + " | greedy |"
        lines += [header, "|---" * (result.true_q.shape[0] + 2) + "|"]
        for iteration in iterations:
            table = result.tables[method][iteration]
            cells = " | ".join(f"{left:.2f} / {right:.2f}" for left, right in table)
            label = n_iters if iteration < 0 else iteration
            lines.append(f"| {label} | {cells} | {result.greedy(method, iteration)} |")
        lines.append("")
    cells = " | ".join(f"{left:.2f} / {right:.2f}" for left, right in result.true_q)
    lines += ["**Q\\***\n", "| | " + " | ".join(f"s{i}" for i in range(result.true_q.shape[0])) + " |"]
    lines += ["|---" * (result.true_q.shape[0] + 1) + "|", f"| L / R | {cells} |", ""]
    return "\n".join(lines)


def chain_figure(result: ChainResult, path: str | os.PathLike, iterations: tuple[int, ...] = (0, 1, 2, -1)) -> None:
    """
    Thesis Fig. 4.4: the Q-table of each method (rows) after successive updates (columns), with the
    greedy action of each state boxed and the dashed maximizer links s, a → s', argmax Q(s', ·).
    """
    n_iters = result.n_iters
    values = np.concatenate([table[list(iterations)].ravel() for table in result.tables.values()])
    vmax = np.abs(values).max()
    fig, axes = plt.subplots(len(METHODS), len(iterations), figsize=(3.0 * len(iterations), 2.2 * len(METHODS)))
    for row, (method, name) in enumerate(METHODS.items()):
        for col, iteration in enumerate(iterations):
            ax = axes[row][col]
            table = result.tables[method][iteration]
            ax.imshow(table.T, cmap="coolwarm_r", vmin=-vmax, vmax=vmax, aspect="auto")
            for state, (left, right) in enumerate(table):
                for action, value in enumerate((left, right)):
                    greedy = action == table[state].argmax()
                    weight = "bold" if greedy else "normal"
                    ax.text(state - 0.1, action, f"{value:.2f}", ha="center", va="center", fontsize=8, weight=weight)
                # where the next state's max points: the value that enters this state's R residual
                if state + 1 < table.shape[0]:
                    target = table[state + 1].argmax()
                    arrow = dict(arrowstyle="->", ls="--", lw=0.8)
                    ax.annotate("", (state + 0.75, target), (state + 0.25, RIGHT), arrowprops=arrow)
            ax.set_xticks(range(table.shape[0]), [f"s{i}" for i in range(table.shape[0])])
            ax.set_yticks([0, 1], ACTION_NAMES)
            label = n_iters if iteration < 0 else iteration
            ax.set_title(f"{name}, update {label}", fontsize=9)
    fig.suptitle(f"Chain MDP, R-only data, lr {result.lr:g} (bold: greedy action)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
