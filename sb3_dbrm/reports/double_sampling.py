"""
Double sampling in the noise sweep (ours, beyond the thesis): is DBRM's degradation with noise the double-sampling bias?

The thesis explains DBRM's degradation under action noise (Fig. 4.2) by the bias of its objective,
E[δ²] = (f - Tf)² + Var(r + γ max_a' f(s', a')). DSBRM minimizes the unbiased E[δ'·δ''] and is otherwise DBRM.
If the bias is the cause, DSBRM degrades no faster than Q-learning. Beside each noise level the report gives
the bias term each trained model's f carries on its env, measured by the determinism check (clones of the env
at states the model's greedy policy visits).
"""

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sb3_dbrm.reports.claims import CAPS, INCONCLUSIVE, Claim, Verdict, all_of, greater, not_worse
from sb3_dbrm.reports.figures import RETURN_RANGES, curve_with_ci, whole_range
from sb3_dbrm.reports.sections import Q_LEARNING_ARMS, q_learning_arm
from sb3_dbrm.reports.stats import mean_ci

ALGOS = {**Q_LEARNING_ARMS, "dbrm": "DBRM", "dsbrm": "DSBRM"}
# the env of the thesis's own noise sweep (Fig. 4.2), whose claim the thesis's family tests
THESIS_NOISE_ENV = "MountainCar-v0"
NOISE_ON_OTHER_ENVS = "(ours) the thesis's §4.2 claim beyond MountainCar: DBRM degrades with noise faster than Q-learning"
FIGURE = "noise_double_sampling.png"


def measure_bias(model: Any, env_id: str, noise_level: float, seed: int, n_states: int = 100) -> dict[str, float]:
    """
    The bias term and ε_dtmn of a trained model on its env, from the determinism check.

    :param model: a DQN-family model
    :param env_id: its env
    :param noise_level: the env's action noise
    :param seed: seed of the check (env reset and clones)
    :param n_states: states visited by the model's greedy policy, each tried with every action in 10 clones
    :return: ``bias_term`` (E[Var(r + γ max_a' f(s', a'))]) and ``epsilon_dtmn`` (γ E[Var V(s')])
    """
    from sb3_dbrm.determinism import check
    from sb3_dbrm.experiments.runs import make_env

    env = make_env(env_id, noise_level)
    try:
        report = check(
            env, n_states=n_states, model=model, policy=lambda obs: model.predict(obs, deterministic=True)[0], seed=seed
        )
    finally:
        env.close()
    assert report.bias_term is not None and report.epsilon_dtmn is not None  # measured: a model was given
    return {"bias_term": float(report.bias_term), "epsilon_dtmn": float(report.epsilon_dtmn)}


def _key(frame: pd.DataFrame) -> list[str]:
    # a run is (sweep, run_id): ids repeat across sweeps (frames without a sweep column key on the id alone)
    return ["sweep", "run_id"] if "sweep" in frame.columns else ["run_id"]


def _finals(frame: pd.DataFrame) -> pd.DataFrame:
    last = frame.groupby(_key(frame))["timestep"].transform("max")
    return frame[frame["timestep"] == last]


def _with_bias(frame: pd.DataFrame, bias: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    # each run's final rows with its measured bias terms, matched on (sweep, run_id) where both have a sweep
    finals = _finals(frame)
    key = [column for column in _key(finals) if column in bias.columns]
    return finals.merge(bias[[*key, *columns]], on=key, how="left")


def _drops(finals: pd.DataFrame, env: str, algo: str, low: float, high: float) -> np.ndarray:
    # paired by seed: the final return at the lowest noise minus at the highest
    table = finals[(finals["env"] == env) & (finals["algo"] == algo)].pivot_table(
        index="seed", columns="noise_level", values="mc_return"
    )
    if low not in table or high not in table:
        return np.array([])
    return (table[low] - table[high]).dropna().to_numpy()


def double_sampling_claims(frame: pd.DataFrame, breakdown: dict[str, float]) -> list[Claim | Verdict]:
    """
    Our claims (the family ``ours``): DSBRM degrades no faster than Q-learning (non-inferiority of minus the drop, the
    env's margin), DBRM degrades faster than DSBRM (superiority), and the thesis's §4.2 claim carried to the envs
    beyond its MountainCar: DBRM degrades faster than Q-learning (superiority; MountainCar is the thesis's own claim,
    tested in its family, so not again here).

    Judged on each env where both compared arms learn at the lowest noise level (mean final return above the
    env's breakdown threshold): a drop needs something to drop from. An env where one does not learn is named in
    the evidence and left out; with no env left the claim is inconclusive. Each arm collects its own data: the arms'
    drops are not paired (each drop pairs one arm's runs of a seed at the two noise levels).

    :param frame: tidy results of the noise sweeps (``algo`` among dqn, dbrm, dsbrm; several ``noise_level`` s)
    :param breakdown: per env, the mean final return a learning agent exceeds
    :return: the three claims, undecided (or decided inconclusive where no env is left)
    """
    finals = _finals(frame)
    levels = sorted(finals["noise_level"].unique())
    low, high = levels[0], levels[-1]
    q, q_name = q_learning_arm(frame)
    options = {"family": "ours", "cap": CAPS["on-policy"]}
    claims: list[Claim | Verdict] = []
    for claim, (a, b), judge, thesis_envs in (
        (
            "(ours) DBRM's degradation with noise is the double-sampling bias: DSBRM degrades no faster than Q-learning",
            ("dsbrm", q),
            lambda env, x, y: not_worse(env, -x, -y, ("minus DSBRM's drop", f"minus {q_name}'s drop"), env=env, **options),
            (),
        ),
        (
            "(ours) DBRM degrades with noise faster than DSBRM",
            ("dbrm", "dsbrm"),
            lambda env, x, y: greater(env, x, y, ("DBRM's drop", "DSBRM's drop"), env=env, **options),
            (),
        ),
        (
            NOISE_ON_OTHER_ENVS,
            ("dbrm", q),
            lambda env, x, y: greater(env, x, y, ("DBRM's drop", f"{q_name}'s drop"), env=env, **options),
            (THESIS_NOISE_ENV,),
        ),
    ):
        parts, skipped = [], []
        for env in sorted(set(finals["env"].unique()) - set(thesis_envs)):
            start = finals[(finals["env"] == env) & (finals["noise_level"] == low)]
            means = {algo: start[start["algo"] == algo]["mc_return"].mean() for algo in (a, b)}
            if any(np.isnan(mean) or mean <= breakdown.get(env, -np.inf) for mean in means.values()):
                names = ", ".join(f"{ALGOS[algo]} {mean:.1f}" for algo, mean in means.items())
                skipped.append(f"{env} (at noise {low:g}: {names}; learning means above {breakdown.get(env, np.nan):g})")
                continue
            parts.append(judge(env, _drops(finals, env, a, low, high), _drops(finals, env, b, low, high)))
        rule = f"on every env where both learn at noise {low:g}, noise {low:g} to {high:g}"
        note = "; left out: " + "; ".join(skipped) if skipped else ""
        if parts:
            claims.append(all_of(claim, parts, rule, note))
        else:
            claims.append(Verdict(claim, rule, INCONCLUSIVE, "no env where both learn" + note))
    return claims


def double_sampling_table(frame: pd.DataFrame, bias: pd.DataFrame) -> str:
    """
    Markdown: per env, algorithm and noise level, the final MC return and the measured bias term and ε_dtmn.

    :param frame: tidy results of the noise sweeps
    :param bias: one row per run: ``run_id``, ``bias_term``, ``epsilon_dtmn``
    :return: the table
    """
    finals = _with_bias(frame, bias, ["bias_term", "epsilon_dtmn"])
    lines = [
        "| env | algo | noise_level | seeds | final MC return | bias term E[Var(r + γ max f(s'))] | ε_dtmn |",
        "|---|---|---:|---:|---|---|---:|",
    ]
    for (env, algo, level), group in finals.groupby(["env", "algo", "noise_level"], sort=True):
        term = mean_ci(group["bias_term"])
        term_text = f"{term.mean:.3g}" + ("" if np.isnan(term.low) else f" [{term.low:.3g}, {term.high:.3g}]")
        lines.append(
            f"| {env} | {ALGOS.get(algo, algo)} | {level:g} | {len(group)} | {mean_ci(group['mc_return'])} | {term_text}"
            f" | {group['epsilon_dtmn'].mean():.3g} |"
        )
    return "\n".join(lines) + "\n"


def double_sampling_figure(frame: pd.DataFrame, bias: pd.DataFrame, path: str | Path) -> None:
    """
    One column per env: the final MC return against the noise level (top) and the bias term (bottom), per algorithm.

    :param frame: tidy results of the noise sweeps
    :param bias: one row per run: ``run_id``, ``bias_term``
    :param path: the PNG to write
    """
    finals = _with_bias(frame, bias, ["bias_term"])
    envs = sorted(finals["env"].unique())
    colors = plt.get_cmap("tab10")
    rows = (("mc_return", "final MC return"), ("bias_term", "bias term"))
    fig, axes = plt.subplots(len(rows), len(envs), figsize=(4.2 * len(envs), 6.4), squeeze=False)
    for col, env in enumerate(envs):
        for row, (column, label) in enumerate(rows):
            ax = axes[row][col]
            for index, algo in enumerate(ALGOS):
                subset = finals[(finals["env"] == env) & (finals["algo"] == algo)].dropna(subset=[column])
                curve = curve_with_ci(subset, "noise_level", column)
                if curve.empty:
                    continue
                ax.plot(curve["noise_level"], curve["mean"], marker="o", label=ALGOS[algo], color=colors(index))
                ax.fill_between(curve["noise_level"], curve["low"], curve["high"], color=colors(index), alpha=0.25, lw=0)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(env)
                if env in RETURN_RANGES:
                    whole_range(ax, finals[finals["env"] == env], column, RETURN_RANGES[env])
            else:  # from 0 (deterministic) over orders of magnitude: linear below 1e-4, logarithmic above
                ax.set_yscale("symlog", linthresh=1e-4)
                ax.set_xlabel("noise level")
    axes[0][0].legend(fontsize="small")
    seeds = finals["seed"].nunique()
    fig.suptitle(
        f"Noise sweep with double sampling (ours): final returns and the bias term of each final model, {seeds} seeds, "
        "mean [95% CI]"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def double_sampling_markdown(frame: pd.DataFrame, bias: pd.DataFrame, out: Path) -> str:
    """The figure (written to ``out``) and the table, as the noise section's second part."""
    double_sampling_figure(frame, bias, out / FIGURE)
    return (
        "\n### Double sampling (ours): DSBRM as a third arm\n\n"
        "DSBRM minimizes E[δ'·δ''] with a second next state drawn from a snapshot of the env, the unbiased squared"
        " Bellman error; it is DBRM at noise 0. The bias term is what DBRM's objective adds to the squared Bellman"
        " error at each final model's f on its env, measured by the determinism check at 100 states its greedy"
        " policy visits (10 clones per state and action).\n\n"
        f"![Double sampling]({FIGURE})\n\n" + double_sampling_table(frame, bias)
    )
