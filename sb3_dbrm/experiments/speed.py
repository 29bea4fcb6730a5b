"""
This machine's speed now, against the rates the planned compute was measured at.

The planned compute (:mod:`sb3_dbrm.experiments.plan`) counts steps at rates measured once, on one day; the same
2-core machine has run 2 to 6 times slower on other days (a shared host), and other jobs slow it further. Before a
long reproduction, :func:`measure_speed` times what its work is, a fleet's DBRM update offline and its steps
learning online (K = 8, CartPole, the thesis settings, one torch thread, a few seconds), and the plan divides the
times of its offline training and of its online learning and collecting by the ratio of each rate to the one
measured with the planned rates.
"""

import platform
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces

from sb3_dbrm.common.thesis import THESIS_HYPERPARAMS
from sb3_dbrm.offline.dataset import TransitionDataset

# the fleet measured: its size and env, and the offline rate measured with the planned rates
# (rates.FLEET_OFFLINE_RATE[8], member-updates per second)
SPEED_MEMBERS = 8
SPEED_ENV = "CartPole-v1"


@dataclass(frozen=True)
class Speed:
    """
    A fleet's rates measured now against the reference ones: offline updates, and online steps (acting and learning).

    :param rate: offline member-updates per second measured now
    :param reference: the same fleet's offline rate when the planned rates were measured
    :param online_rate: agent-steps per second of the same fleet learning online, measured now (``None``: not measured)
    :param online_reference: the same fleet's online rate when the planned rates were measured
    """

    rate: float
    reference: float
    online_rate: float | None = None
    online_reference: float | None = None

    @property
    def factor(self) -> float:
        """How fast this machine updates offline now, relative to then (0.5: twice as slow)."""
        return self.rate / self.reference

    @property
    def online_factor(self) -> float:
        """How fast it learns online now, relative to then (the offline factor where the online one is not measured)."""
        if self.online_rate is None or self.online_reference is None:
            return self.factor
        return self.online_rate / self.online_reference


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else ``platform.processor()``), printed beside every timing."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def random_dataset(env_id: str, n: int, seed: int = 0) -> TransitionDataset:
    """
    n random transitions in the env's spaces: for timing updates, whose cost does not depend on the data.

    :param env_id: a registered env with a Box observation space and Discrete actions
    :param n: transitions
    :param seed: seed of the draws
    :return: the dataset
    """
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    space, action_space = env.observation_space, env.action_space
    env.close()
    assert isinstance(space, spaces.Box) and isinstance(action_space, spaces.Discrete)
    low, high = np.maximum(space.low, -1), np.minimum(space.high, 1)
    observations = rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)
    next_observations = rng.uniform(low, high, size=(n, *space.shape)).astype(np.float32)
    terminated = rng.random(n) < 0.01
    return TransitionDataset(
        observations,
        rng.integers(action_space.n, size=n),
        -np.ones(n, dtype=np.float32),
        next_observations,
        terminated,
        np.zeros(n, dtype=bool),
        space,
        action_space,
    )


def measure_speed(reference: float, steps: int = 300, online_reference: float | None = None) -> Speed:
    """
    Time ``steps`` offline updates of a DBRM fleet of :data:`SPEED_MEMBERS` on random CartPole transitions, and with
    ``online_reference``, ``steps`` online steps of the same fleet learning (one update a step).

    :param reference: the same fleet's offline rate when the planned rates were measured (member-updates per second)
    :param steps: updates timed (after 20 of warm-up), and online steps
    :param online_reference: the same fleet's online rate then (agent-steps per second), or ``None``: offline only
    :return: the rates now, against the references
    """
    from sb3_dbrm.fleet import Fleet

    for name, value in (("reference", reference), ("online_reference", online_reference)):
        if value is not None and value <= 0:
            raise ValueError(f"`{name}` must be > 0 (got {value})")
    threads = th.get_num_threads()
    th.set_num_threads(1)  # as each task of a reproduction runs
    try:
        fleet = Fleet("dbrm", SPEED_ENV, seeds=range(SPEED_MEMBERS), device="cpu", **THESIS_HYPERPARAMS)
        dataset = random_dataset(SPEED_ENV, 5_000)
        fleet.learn_offline(dataset, 20, log_interval=20)  # warm-up
        start = time.perf_counter()
        fleet.learn_offline(dataset, steps, log_interval=steps)
        rate = SPEED_MEMBERS * steps / (time.perf_counter() - start)
        fleet.close()
        online_rate = None
        if online_reference is not None:
            # learning from the 20th step: nearly every step timed is an env step and an update, as in the rates
            settings = {**THESIS_HYPERPARAMS, "learning_starts": 20}
            fleet = Fleet("dbrm", SPEED_ENV, seeds=range(SPEED_MEMBERS), device="cpu", **settings)
            start = time.perf_counter()
            fleet.learn(20 + steps, log_interval=20 + steps)
            online_rate = SPEED_MEMBERS * (20 + steps) / (time.perf_counter() - start)
            fleet.close()
    finally:
        th.set_num_threads(threads)
    return Speed(rate, reference, online_rate, online_reference)


def speed_table_lines(rows: list[dict[str, str]]) -> list[str]:
    """
    The markdown table of ``benchmarks/fleet.py --out``'s ``speed.csv``: the fleet's rate and its ratio to the
    baseline measured in the same run, per mode and K (``docs/fleet.md`` holds it; ``tests/test_fleet_speed_doc.py``
    checks that the two agree).

    :param rows: the CSV's rows (``csv.DictReader``)
    :return: the table's lines
    """
    fleet = [row for row in rows if row["contender"] == "fleet_dbrm"]
    sizes = sorted({int(row["k"]) for row in fleet})
    lines = [
        "| mode | env | baseline (rate) | " + " | ".join(f"K={k}" for k in sizes) + " |",
        "|---|---|---:|" + "---:|" * len(sizes),
    ]
    for mode, env in dict.fromkeys((row["mode"], row["env"]) for row in fleet):
        cells = {int(row["k"]): row for row in fleet if (row["mode"], row["env"]) == (mode, env)}
        first = next(iter(cells.values()))
        baseline = f"{first['baseline']} ({float(first['baseline_rate']):.0f}/s)"
        values = [f"{float(cells[k]['rate']):.0f} ({float(cells[k]['ratio']):.1f}×)" if k in cells else "" for k in sizes]
        lines.append(f"| {mode} | {env} | {baseline} | " + " | ".join(values) + " |")
    return lines
