"""Where the p-norm study's Acrobot-v1 agents go: their greedy trajectories against their datasets' coverage.

    python benchmarks/pnorm_coverage.py [--runs results/thesis/runs] [--p 2] [--restarts 20] [--horizon 200]
        [--out results/thesis/pnorm_coverage.csv]

In the thesis profile's p-norm study five of ten seeds fail Acrobot-v1 at every p, their Q positive at the
initial states (about +50, where every return is negative) with a residual on their data as small as the
learning seeds'. For each seed's agent (PNormDBRM with the given p) this script plays greedy episodes from seeded
initial states and measures, per seed: the residual along them (|Q(s, π(s)) - r - γ max Q(s')|, thesis B.4),
the mean Q there, and how far the states visited are from the seed's dataset: the distance from each visited
state to its nearest dataset state, over the median distance from a dataset state to its nearest other one
(distances in the observation scaled by the dataset's standard deviations). A ratio near 1 means the data cover
where the agent goes; large ratios mean the agent acts where its Q was never fitted. It also gives the largest
|angular velocity| reached against the dataset's 99.9th percentile, and, of the 32 dataset transitions nearest
each visited state, the share that took the agent's greedy action there (1/3 is what uniform data give), the
share of the agent's steps at each torque, and how much of the residual's pull on Q(s, a) DBRM's gradient keeps
along the way (:func:`gradient_ratio`); and over the whole dataset (:func:`on_data`): the mean squared residual,
the share of transitions with |δ| > 1 and their share of Σδ², and where Q is positive.
Needs the study's run folder.
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from scipy.spatial import cKDTree
from seed_or_dataset import study_dataset  # benchmarks/, beside this script

from sb3_dbrm import PNormDBRM
from sb3_dbrm.common.diagnostics import q_values
from sb3_dbrm.experiments.storage import atomic_write_bytes
from sb3_dbrm.reports.sections import BREAKDOWN

ENV = "Acrobot-v1"
NEIGHBORS = 32
GRADIENT_SAMPLES = 200
SLOW = 0.5  # |θ1'| and |θ2'| below this: near rest
VELOCITIES = [4, 5]  # Acrobot's observation: cos θ1, sin θ1, cos θ2, sin θ2, θ1', θ2'


def on_data(model: PNormDBRM, data: dict[str, np.ndarray], chunk: int = 100_000) -> dict[str, float]:
    """The agent's residual over its whole dataset, where it is large, and where its Q is positive."""
    residuals, top = [], []
    for start in range(0, len(data["actions"]), chunk):
        part = slice(start, start + chunk)
        q, q_next = q_values(model, data["observations"][part]), q_values(model, data["next_observations"][part])
        continuation = model.gamma * (1.0 - data["terminated"][part])
        taken = q[np.arange(len(q)), data["actions"][part]]
        residuals.append(taken - data["rewards"][part] - continuation * q_next.max(axis=1))
        top.append(q.max(axis=1))
    delta, q_max = np.concatenate(residuals), np.concatenate(top)
    large = np.abs(delta) > 1.0
    slow = (np.abs(data["observations"][:, VELOCITIES]) < SLOW).all(axis=1)
    return {
        "data_residual_sq": float(np.mean(delta**2)),
        "data_large_residual_share": float(large.mean()),
        "data_large_residual_weight": float(np.sum(delta[large] ** 2) / np.sum(delta**2)),
        "data_q_positive": float(np.mean(q_max > 0)),
        "data_slow_share": float(slow.mean()),
        "data_slow_q_positive": float(np.mean(q_max[slow] > 0)),
    }


def gradient_ratio(model: PNormDBRM, transitions: list[tuple[np.ndarray, int, np.ndarray, bool]]) -> float:
    """
    Median over transitions of |∇θ (Q(s, a) - γ max Q(s'))| / |∇θ Q(s, a)|: how much of the residual's pull on
    Q(s, a) the full gradient keeps (near 1 - γ where s' ≈ s, near 1 where Q(s') moves independently).
    """
    params = [param for param in model.q_net.parameters() if param.requires_grad]
    ratios = []
    for obs, action, next_obs, terminated in transitions:
        q = model.q_net(th.as_tensor(obs[None], dtype=th.float32))[0, action]
        q_next = model.q_net(th.as_tensor(next_obs[None], dtype=th.float32)).max()
        residual = q - (0.0 if terminated else model.gamma) * q_next
        grad_q = th.cat([g.flatten() for g in th.autograd.grad(q, params, retain_graph=True)])
        grad_residual = th.cat([g.flatten() for g in th.autograd.grad(residual, params)])
        ratios.append(float(grad_residual.norm() / grad_q.norm()))
    return float(np.median(ratios))


def probe(model: PNormDBRM, data: dict[str, np.ndarray], restarts: int, horizon: int, seed: int) -> dict[str, float]:
    """One agent's greedy trajectories: residual, Q, distance to its dataset and its actions' share there."""
    observations, actions = data["observations"], data["actions"]
    scale = observations.std(axis=0)
    tree = cKDTree(observations / scale)
    sample = observations[np.random.default_rng(seed).choice(len(observations), 2_000, replace=False)] / scale
    typical = float(np.median(tree.query(sample, k=2)[0][:, 1]))  # nearest other dataset state
    env = gym.make(ENV)
    transitions, residuals, values = [], [], []
    for restart in range(restarts):
        obs, _ = env.reset(seed=seed + restart)
        q = q_values(model, obs[None])[0]
        for _ in range(horizon):
            action = int(np.argmax(q))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            q_next = q_values(model, next_obs[None])[0]
            residuals.append(abs(q[action] - reward - (0.0 if terminated else model.gamma) * q_next.max()))
            transitions.append((obs, action, next_obs, terminated))
            values.append(q[action])
            if terminated or truncated:
                break
            obs, q = next_obs, q_next
    visited = np.asarray([transition[0] for transition in transitions])
    greedy = np.asarray([transition[1] for transition in transitions])
    # the nearest dataset state of each visited one, and of its NEIGHBORS nearest, the share taking the agent's action
    distances, neighbors = tree.query(visited / scale, k=NEIGHBORS)
    distances = distances[:, 0] / typical
    share = (actions[neighbors] == greedy[:, None]).mean()
    velocity = np.abs(visited[:, VELOCITIES]).max(axis=0)
    data_velocity = np.quantile(np.abs(observations[:, VELOCITIES]), 0.999, axis=0)
    return {
        "steps": len(visited),
        "residual": float(np.mean(residuals)),
        "q": float(np.mean(values)),
        "greedy_action_share": float(share),
        "gradient_ratio": gradient_ratio(model, transitions[:: max(1, len(transitions) // GRADIENT_SAMPLES)]),
        # Acrobot's actions: torque -1, 0, +1
        **{f"steps_torque_{torque:+d}": float(np.mean(greedy == a)) for a, torque in enumerate((-1, 0, 1))},
        "distance_median": float(np.median(distances)),
        "distance_p90": float(np.quantile(distances, 0.9)),
        "velocity1_max": float(velocity[0]),
        "velocity2_max": float(velocity[1]),
        "data_velocity1_q999": float(data_velocity[0]),
        "data_velocity2_q999": float(data_velocity[1]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("results/thesis/runs"))
    parser.add_argument("--p", type=float, default=2.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--restarts", type=int, default=20)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("results/thesis/pnorm_coverage.csv"))
    args = parser.parse_args()
    rows = []
    for seed in args.seeds:
        folder = args.runs / "pnorm_offline" / f"pnorm_dbrm_{ENV}_noise0.0_seed{seed}_p{args.p:g}"
        final = pd.read_csv(folder / "results.csv").iloc[-1]
        model = PNormDBRM.load(folder / "model.zip", device="cpu")
        row = {"seed": seed, "p": args.p, "final_return": final["mc_return"], "q0": final["q0"]}
        data = dict(np.load(study_dataset(args.runs / "datasets", seed)))
        rows.append(row | probe(model, data, args.restarts, args.horizon, seed=1_000 * seed) | on_data(model, data))
        print(pd.DataFrame([rows[-1]]).round(3).to_string(index=False, header=len(rows) == 1), flush=True)
    frame = pd.DataFrame(rows)
    atomic_write_bytes(args.out, frame.to_csv(index=False).encode())
    fails = frame["final_return"] < BREAKDOWN[ENV]
    for name, group in (("failing", frame[fails]), ("learning", frame[~fails])):
        print(
            f"{name} seeds {group['seed'].tolist()}: residual {group['residual'].mean():.3f}, Q {group['q'].mean():.1f}, "
            f"distance to data (median) {group['distance_median'].mean():.2f}, (90th percentile) "
            f"{group['distance_p90'].mean():.2f}, share of the agent's action among the nearest data "
            f"{group['greedy_action_share'].mean():.2f}, gradient ratio {group['gradient_ratio'].mean():.3f}; on the data: "
            f"mean δ² {group['data_residual_sq'].mean():.4f}, |δ| > 1 on {group['data_large_residual_share'].mean():.2%} "
            f"({group['data_large_residual_weight'].mean():.2f} of Σδ²), Q > 0 on {group['data_q_positive'].mean():.1%} "
            f"of states ({group['data_slow_q_positive'].mean():.1%} of those near rest)"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
