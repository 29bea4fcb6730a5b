"""
Each environment's return span, and the margins and thresholds taken from it (``docs/statistics.md``).

The span of an env runs from random play (measured: uniformly random actions, the env's own time limit,
:func:`random_play_returns`, committed as ``results/random_play.csv``) to the best known return (cited:
:data:`BEST_KNOWN`). A margin, the smallest difference in return that matters, is a fixed fraction of the span
(:data:`PRIMARY_FRACTION`, with :data:`SENSITIVITY_FRACTIONS` for the report's sensitivity table).

``python -m sb3_dbrm.reports.margins measure [--episodes N] [--out results/random_play.csv]`` measures random play;
``python -m sb3_dbrm.reports.margins doc [--write]`` prints the spans table of ``docs/statistics.md`` (``--write``
puts it between the doc's markers, where ``tests/test_statistics_doc.py`` reads it back).
"""

import argparse
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd

# The primary margin: 5% of the span between random play and the best known return; the sensitivity table's
PRIMARY_FRACTION = 0.05
SENSITIVITY_FRACTIONS = (0.025, 0.05, 0.10)
# Random play: the mean undiscounted return of uniformly random actions over RANDOM_PLAY_EPISODES episodes, the env's
# own time limit, episode i reset with seed i and the action space seeded with 0 (results/random_play.csv)
RANDOM_PLAY_EPISODES = 1_000
RANDOM_PLAY = {"CartPole-v1": 22.197, "Acrobot-v1": -499.093, "MountainCar-v0": -200.0}


@dataclass(frozen=True)
class Best:
    """
    The best known return of an env and where it comes from.

    :param value: the return
    :param source: the citation
    """

    value: float
    source: str


# rl-baselines3-zoo's benchmark.md (commit 0088472), the best mean reward over its trained agents; CartPole's is also
# the env's largest return: its time limit is 500 steps of reward 1
BEST_KNOWN = {
    "CartPole-v1": Best(500.0, "the env's largest return (500 steps of reward 1); every rl-zoo3 agent reaches it"),
    "Acrobot-v1": Best(-69.135, "rl-zoo3 benchmark.md, QR-DQN (100k steps), the best of its agents"),
    "MountainCar-v0": Best(-100.849, "rl-zoo3 benchmark.md, DQN (120k steps), the best of its agents"),
}
ENVS = tuple(BEST_KNOWN)

DOC = Path("docs/statistics.md")
SPANS_START, SPANS_END = "<!-- spans:start -->\n", "<!-- spans:end -->"


def span(env_id: str) -> float:
    """
    The best known return minus the return of random play.

    :param env_id: one of :data:`ENVS`
    :return: the span
    """
    return BEST_KNOWN[env_id].value - RANDOM_PLAY[env_id]


def margin(env_id: str, fraction: float = PRIMARY_FRACTION) -> float:
    """
    The smallest difference in return that matters on an env: ``fraction`` of its span.

    :param env_id: one of :data:`ENVS`
    :param fraction: the fraction of the span
    :return: the margin, in return
    """
    return fraction * span(env_id)


def random_play_returns(env_id: str, episodes: int = RANDOM_PLAY_EPISODES, seed: int = 0) -> np.ndarray:
    """
    Undiscounted returns of uniformly random actions, episode ``i`` reset with seed ``seed + i``.

    :param env_id: the env
    :param episodes: how many
    :param seed: seed of the first reset and of the action space
    :return: one return per episode
    """
    env = gym.make(env_id)
    env.action_space.seed(seed)
    returns = np.zeros(episodes)
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        done = False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            returns[episode] += float(reward)
            done = terminated or truncated
    env.close()
    return returns


def random_play_frame(episodes: int = RANDOM_PLAY_EPISODES) -> pd.DataFrame:
    """
    Random play on every env of :data:`ENVS`: one row per episode (``env``, ``episode``, ``return``).

    :param episodes: episodes per env
    :return: the frame
    """
    frames = [
        pd.DataFrame({"env": env_id, "episode": np.arange(episodes), "return": random_play_returns(env_id, episodes)})
        for env_id in ENVS
    ]
    return pd.concat(frames, ignore_index=True)


def spans_table(fractions: tuple[float, ...] = SENSITIVITY_FRACTIONS) -> str:
    """
    Markdown: per env, random play, the best known return and its source, the span and the margins.

    :param fractions: the margins' fractions of the span
    :return: the table
    """
    lines = [
        "| env | random play | best known | source of the best known | span | "
        + " | ".join(f"margin {fraction:.1%}" for fraction in fractions)
        + " |",
        "|---|---:|---:|---|---:|" + "---:|" * len(fractions),
    ]
    for env_id in ENVS:
        margins = " | ".join(f"{margin(env_id, fraction):.2f}" for fraction in fractions)
        lines.append(
            f"| {env_id} | {RANDOM_PLAY[env_id]:.2f} | {BEST_KNOWN[env_id].value:g} | {BEST_KNOWN[env_id].source} | "
            f"{span(env_id):.2f} | {margins} |"
        )
    return "\n".join(lines) + "\n"


def write_between(path: Path, start: str, end: str, text: str) -> None:
    """
    Replace what lies between two markers of a file.

    :param path: the file
    :param start: the opening marker, with its newline
    :param end: the closing marker
    :param text: the new text (ending with a newline)
    """
    content = path.read_text()
    first, last = content.index(start) + len(start), content.index(end)
    path.write_text(content[:first] + text + content[last:])


def main(argv: list[str] | None = None) -> int:
    """Command line; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dbrm.reports.margins", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    measure = commands.add_parser("measure", help="random play on every env, to a CSV")
    measure.add_argument("--episodes", type=int, default=RANDOM_PLAY_EPISODES)
    measure.add_argument("--out", type=Path, default=Path("results/random_play.csv"))
    doc = commands.add_parser("doc", help="the spans table of docs/statistics.md")
    doc.add_argument("--write", action="store_true", help="put it between the doc's markers")
    args = parser.parse_args(argv)
    if args.command == "measure":
        frame = random_play_frame(args.episodes)
        frame.to_csv(args.out, index=False)
        print(frame.groupby("env", sort=False)["return"].agg(["mean", "std", "count"]).round(2).to_string())
        return 0
    table = spans_table()
    print(table, end="")
    if args.write:
        write_between(DOC, SPANS_START, SPANS_END, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
