"""Fleet throughput against SB3 measured in the same run: online agent-steps/s, offline member-updates/s, memory, FLOP/s.

    python benchmarks/fleet.py [--envs CartPole-v1 Acrobot-v1 MountainCar-v0] [--sizes 1 8 32 128] [--threads 1]
        [--out results/fleet]

- Online: SB3's DQN and the project's DBRM (one model, one process), each after its ``learning_starts``
  transitions, learning ``--sb3-steps`` steps; fleets of DBRM (and DQN at the largest size) of K members
  timed over ``--fleet-steps`` steps after their ``learning_starts``. Every contender runs once a round, in
  turn, for ``--rounds`` rounds; each rate is the median over the rounds. Thesis settings throughout: every step
  is an environment step and a gradient step of every member.
- Offline: ``train_offline`` (DBRM and DQN) against ``Fleet.learn_offline`` on one shared dataset of random
  CartPole transitions, in member-updates (gradient steps of one member) per second.
- Memory per member: the bytes of its replay buffer, parameters, Adam moments and target network.
- FLOP/s at the largest K: the matrix products of one update (forward, the weight gradients, the input
  gradients of every layer but the first), times the measured update rate, beside the rate of the same
  products run back to back without autograd (``torch.bmm``): what this machine's BLAS reaches on these shapes.
- The thesis profile's compute: its agent-steps and gradient steps, in hours at SB3's and at the fleet's rates.

With ``--out``, the rates and ratios go to ``speed.csv`` there (one row per contender, with the CPU model and the
baseline measured in the same run) and the ratio against K to ``speed.png``.
"""

import argparse
import csv
import itertools
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import torch as th
from stable_baselines3 import DQN

from sb3_dbrm import DBRM
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.experiments.speed import cpu_model, random_dataset
from sb3_dbrm.fleet import Fleet
from sb3_dbrm.offline import TransitionDataset, train_offline

LEARNING_STARTS = THESIS_HYPERPARAMS["learning_starts"]


def sb3_online_timer(model_class: type[DQN], env_id: str, steps: int) -> Callable[[], float]:
    """A function timing ``steps`` environment steps of one SB3 model (its buffer filled to learning_starts first)."""
    hyperparams = THESIS_DQN_HYPERPARAMS if model_class is DQN else THESIS_HYPERPARAMS
    model = model_class("MlpPolicy", env_id, seed=0, device="cpu", **hyperparams)
    model.learn(LEARNING_STARTS)

    def run() -> float:
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)

    return run


def fleet_online_timer(algo: str, env_id: str, k: int, steps: int) -> Callable[[], float]:
    """A function timing a fleet of k members over ``steps`` steps after its learning_starts (agent-steps/s)."""
    fleet = Fleet(algo, env_id, seeds=range(k), device="cpu")
    marks: dict[str, float] = {}
    step = fleet._online_step

    def timed_step(*args, **kwargs) -> None:
        if fleet.num_timesteps == LEARNING_STARTS:
            marks["start"] = time.perf_counter()
        step(*args, **kwargs)

    fleet._online_step = timed_step  # type: ignore[method-assign]

    def run() -> float:
        fleet.learn(LEARNING_STARTS + steps)
        return k * steps / (time.perf_counter() - marks["start"])

    return run


def interleaved_medians(timers: dict[str, Callable[[], float]], rounds: int) -> dict[str, float]:
    """Each timer's median rate over rounds, the timers taking turns so that a slow patch of the machine hits all alike."""
    rates: dict[str, list[float]] = {name: [] for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            rates[name].append(timer())
    return {name: statistics.median(values) for name, values in rates.items()}


def sb3_offline_timer(model_class: type[DQN], dataset: TransitionDataset, env_id: str, steps: int) -> Callable[[], float]:
    """A function timing ``steps`` gradient steps of train_offline."""
    hyperparams = THESIS_DQN_HYPERPARAMS if model_class is DQN else THESIS_HYPERPARAMS
    model = model_class("MlpPolicy", env_id, seed=0, device="cpu", **hyperparams)

    def run() -> float:
        start = time.perf_counter()
        train_offline(model, dataset, steps, log_interval=steps)
        return steps / (time.perf_counter() - start)

    return run


def fleet_offline_timer(algo: str, dataset: TransitionDataset, env_id: str, k: int, steps: int) -> Callable[[], float]:
    """A function timing ``steps`` gradient steps of learn_offline on one shared dataset (member-updates/s)."""
    fleet = Fleet(algo, env_id, seeds=range(k), device="cpu")
    fleet.learn_offline(dataset, 20, log_interval=20)  # warm-up

    def run() -> float:
        start = time.perf_counter()
        fleet.learn_offline(dataset, steps, log_interval=steps)
        return k * steps / (time.perf_counter() - start)

    return run


def memory_per_member(algo: str, env_id: str, k: int) -> dict[str, float]:
    """Bytes per member of the online fleet's tensors."""
    fleet = Fleet(algo, env_id, seeds=range(k), device="cpu")
    fleet.learn(1)
    assert fleet.buffer is not None
    params = sum(p.numel() * p.element_size() for p in fleet.q_net.parameters())
    target = 0 if fleet.q_target is None else params
    return {
        "buffer": fleet.buffer.data.numel() * 4 / k,
        "parameters": params / k,
        "adam": 2 * params / k,
        "target": target / k,
    }


def update_flops(layer_sizes: list[int], rows: int) -> float:
    """Multiply-adds × 2 of one member's update: forward, weight gradients, input gradients past the first layer."""
    flops = 0.0
    for i, (n_in, n_out) in enumerate(itertools.pairwise(layer_sizes)):
        products = 2 if i == 0 else 3
        flops += products * 2.0 * rows * n_in * n_out
    return flops


def batched_product_rate(layer_sizes: list[int], rows: int, k: int, repeats: int = 50) -> float:
    """FLOP/s of the update's matrix products (same shapes, same count) run back to back with torch.bmm."""
    shapes = list(itertools.pairwise(layer_sizes))
    operands = []
    for i, (n_in, n_out) in enumerate(shapes):
        x, w, g = th.randn(k, rows, n_in), th.randn(k, n_in, n_out), th.randn(k, rows, n_out)
        operands.append((x, w))  # forward
        operands.append((x.transpose(1, 2), g))  # weight gradient
        if i > 0:
            operands.append((g, w.transpose(1, 2)))  # input gradient
    for a, b in operands:
        th.bmm(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        for a, b in operands:
            th.bmm(a, b)
    seconds = (time.perf_counter() - start) / repeats
    return k * update_flops(layer_sizes, rows) / seconds


def kernel_floor_seconds(layer_sizes: list[int], rows: int, k: int, repeats: int = 30) -> float:
    """
    Seconds of one update's unavoidable kernels run back to back: the matrix products of :func:`batched_product_rate`,
    PyTorch's tanh over every hidden activation (the fleet computes the activations with the SB3 class's own
    ``tanh`` to give its numbers bit for bit) and one fused Adam step over the parameters.
    """
    shapes = list(itertools.pairwise(layer_sizes))
    operands = []
    for i, (n_in, n_out) in enumerate(shapes):
        x, w, g = th.randn(k, rows, n_in), th.randn(k, n_in, n_out), th.randn(k, rows, n_out)
        operands += [(x, w), (x.transpose(1, 2), g)] + ([(g, w.transpose(1, 2))] if i > 0 else [])
    hidden = [th.randn(k, rows, n_out) for _, n_out in shapes[:-1]]
    n_params = k * sum(n_in * n_out + n_out for n_in, n_out in shapes)
    adam = [th.zeros(n_params) for _ in range(4)]
    step = th.zeros(())

    def once() -> None:
        for a, b in operands:
            th.bmm(a, b)
        for h in hidden:
            th.tanh(h)
        th._fused_adam_(
            *([tensor] for tensor in adam),
            [],
            [step],
            amsgrad=False,
            lr=1e-9,
            beta1=0.9,
            beta2=0.999,
            weight_decay=0.0,
            eps=1e-8,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )

    once()
    start = time.perf_counter()
    for _ in range(repeats):
        once()
    return (time.perf_counter() - start) / repeats


def thesis_compute() -> tuple[int, int]:
    """Agent-steps (online runs and dataset collection) and gradient steps (offline runs) of the thesis profile."""
    from sb3_dbrm.experiments.profiles import SPEC_FILES, profile_spec

    agent_steps = gradient_steps = 0
    datasets: dict[str, int] = {}
    for experiment in SPEC_FILES:
        spec = profile_spec(experiment, "thesis")
        for run in spec.runs:
            if run.mode == "online":
                agent_steps += run.n_timesteps
            else:
                gradient_steps += run.n_timesteps
                assert run.dataset is not None
                collect = run.dataset.n_steps + (run.dataset.train_timesteps or 0)
                datasets[run.dataset.dataset_id] = collect
    return agent_steps + sum(datasets.values()), gradient_steps


def write_results(out: Path, rows: list[dict]) -> None:
    """``speed.csv`` (every rate with its baseline and ratio) and ``speed.png`` (the ratio against K)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with open(out / "speed.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fig, ax = plt.subplots(figsize=(6, 4))
    fleet = [row for row in rows if row["contender"] == "fleet_dbrm"]
    for mode, env in dict.fromkeys((row["mode"], row["env"]) for row in fleet):
        points = sorted((int(row["k"]), float(row["ratio"])) for row in fleet if (row["mode"], row["env"]) == (mode, env))
        ax.plot([k for k, _ in points], [ratio for _, ratio in points], marker="o", label=f"{mode}, {env}")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("fleet size K (members)")
    ax.set_ylabel("rate / SB3's (same run)")
    ax.set_title(f"Fleet DBRM against one SB3 model per process\n{rows[0]['cpu']}, one torch thread", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "speed.png", dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1, 8, 32, 128])
    parser.add_argument("--sb3-steps", type=int, default=2_000, help="SB3 steps per round")
    parser.add_argument("--fleet-steps", type=int, default=500, help="fleet steps timed after learning_starts")
    parser.add_argument("--offline-steps", type=int, default=300, help="fleet gradient steps timed")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", type=Path, default=None, help="folder for speed.csv and speed.png")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    largest = max(args.sizes)
    cpu = cpu_model()
    print(f"{cpu}; torch {th.__version__}, {th.get_num_threads()} thread(s); thesis settings; rates in agent-steps/s\n")
    records: list[dict] = []

    def record(mode: str, env_id: str, contender: str, k: int, rate: float, base: float, baseline: str) -> None:
        records.append(
            dict(
                mode=mode,
                env=env_id,
                contender=contender,
                k=k,
                rate=round(rate, 1),
                baseline=baseline,
                baseline_rate=round(base, 1),
                ratio=round(rate / base, 2),
                cpu=cpu,
                threads=th.get_num_threads(),
            )
        )

    online: dict[str, dict[str, float]] = {}
    print("## Online (environment step + gradient step of every member)\n")
    print(f"| env | SB3 DQN | DBRM | {' | '.join(f'fleet K={k}' for k in args.sizes)} | DQN fleet K={largest} |")
    print("|---|" + "---:|" * (len(args.sizes) + 3))
    for env_id in args.envs:
        timers = {
            "dqn": sb3_online_timer(DQN, env_id, args.sb3_steps),
            "dbrm": sb3_online_timer(DBRM, env_id, args.sb3_steps),
            **{f"fleet{k}": fleet_online_timer("dbrm", env_id, k, args.fleet_steps) for k in args.sizes},
            "dqn_fleet": fleet_online_timer("dqn", env_id, largest, args.fleet_steps),
        }
        rates = interleaved_medians(timers, args.rounds)
        online[env_id] = rates
        base = rates["dqn"]
        cells = [f"{rates['dqn']:.0f}", f"{rates['dbrm']:.0f} ({rates['dbrm'] / base:.2f}×)"]
        cells += [f"{rates[f'fleet{k}']:.0f} ({rates[f'fleet{k}'] / base:.1f}×)" for k in args.sizes]
        cells.append(f"{rates['dqn_fleet']:.0f} ({rates['dqn_fleet'] / base:.1f}×)")
        print(f"| {env_id} | " + " | ".join(cells) + " |", flush=True)
        record("online", env_id, "sb3_dbrm", 0, rates["dbrm"], base, "sb3_dqn")
        for k in args.sizes:
            record("online", env_id, "fleet_dbrm", k, rates[f"fleet{k}"], base, "sb3_dqn")
        record("online", env_id, "fleet_dqn", largest, rates["dqn_fleet"], base, "sb3_dqn")

    print("\n## Offline (member gradient steps per second, one shared 50k-transition dataset)\n")
    dataset = random_dataset(args.envs[0], 50_000)
    offline_timers = {
        "dqn": sb3_offline_timer(DQN, dataset, args.envs[0], 4 * args.offline_steps),
        "dbrm": sb3_offline_timer(DBRM, dataset, args.envs[0], 4 * args.offline_steps),
        **{f"fleet{k}": fleet_offline_timer("dbrm", dataset, args.envs[0], k, args.offline_steps) for k in args.sizes},
    }
    offline = interleaved_medians(offline_timers, args.rounds)
    base = offline["dbrm"]
    print(f"| {args.envs[0]} | train_offline DQN | train_offline DBRM | {' | '.join(f'fleet K={k}' for k in args.sizes)} |")
    print("|---|" + "---:|" * (len(args.sizes) + 2))
    cells = [f"{offline['dqn']:.0f}", f"{offline['dbrm']:.0f}"]
    cells += [f"{offline[f'fleet{k}']:.0f} ({offline[f'fleet{k}'] / base:.1f}×)" for k in args.sizes]
    print("| member-updates/s | " + " | ".join(cells) + " |")
    print(f"\n(ratios against train_offline DBRM, measured in the same run; {cpu})")
    for k in args.sizes:
        record("offline", args.envs[0], "fleet_dbrm", k, offline[f"fleet{k}"], base, "train_offline_dbrm")

    print(f"\n## Memory per member (online, buffer {THESIS_HYPERPARAMS['buffer_size']}, K={largest})\n")
    print("| env | algo | replay buffer | parameters | Adam | target | total |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for env_id in args.envs:
        for algo in ("dbrm", "dqn"):
            memory = memory_per_member(algo, env_id, largest)
            cells = [f"{value / 2**20:.2f} MiB" for value in memory.values()]
            print(f"| {env_id} | {algo} | " + " | ".join(cells) + f" | {sum(memory.values()) / 2**20:.2f} MiB |")

    layer_sizes = [gym.make(args.envs[0]).observation_space.shape[0], 64, 64, gym.make(args.envs[0]).action_space.n]
    rows = 2 * THESIS_HYPERPARAMS["batch_size"]  # DBRM's joint forward pass over s and s'
    reached = offline[f"fleet{largest}"] * update_flops(layer_sizes, rows)
    limit = batched_product_rate(layer_sizes, rows, largest)
    print(f"\n## Arithmetic rate at K={largest} ({args.envs[0]}, DBRM offline update)\n")
    print(f"update's matrix products: {reached / 1e9:.1f} GFLOP/s; the same products with torch.bmm: {limit / 1e9:.1f}")
    print(f"fraction of the batched-product rate: {reached / limit:.0%} ({cpu})")
    floor = kernel_floor_seconds(layer_sizes, rows, largest)
    update_seconds = largest / offline[f"fleet{largest}"]
    print(
        f"one update: {update_seconds * 1e3:.2f} ms; its products, tanh and Adam back to back: {floor * 1e3:.2f} ms "
        f"({floor / update_seconds:.0%} of the update)"
    )

    agent_steps, gradient_steps = thesis_compute()
    print("\n## The thesis profile's compute on this machine (one core)\n")
    print(f"agent-steps (online runs, datasets): {agent_steps / 1e6:.1f}M; gradient steps: {gradient_steps / 1e6:.1f}M")
    sb3_hours = (agent_steps / statistics.mean(online[e]["dbrm"] for e in online) + gradient_steps / offline["dbrm"]) / 3600
    fleet_online = statistics.mean(online[e][f"fleet{min(32, largest)}"] for e in online)
    fleet_hours = (agent_steps / fleet_online + gradient_steps / offline[f"fleet{min(32, largest)}"]) / 3600
    k = min(32, largest)
    print(f"one SB3 model per process: {sb3_hours:.1f} core-hours; fleets of K={k}: {fleet_hours:.1f} core-hours")
    if args.out is not None:
        write_results(args.out, records)
        print(f"\nwrote {args.out / 'speed.csv'} and {args.out / 'speed.png'}")


if __name__ == "__main__":
    main()
