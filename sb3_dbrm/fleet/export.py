"""
A fleet's members as SB3 models: ``member(k)`` (weights, target network, Adam state, replay buffer, counters), ``save``
(one SB3 zip per member), and what is measured over the members' buffers.
"""

import json
import os
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3 import DQN

from sb3_dbrm.common.buffers import DoubleSampleReplayBuffer
from sb3_dbrm.fleet.restore import FleetRestore
from sb3_dbrm.fleet.settings import Q_LEARNING, make_member_env


class FleetExport(FleetRestore):
    """Each member as an ordinary model of its SB3 class."""

    def member(self, k: int) -> DQN:
        """
        Member k as an ordinary SB3 model of its class: weights, Adam state, replay buffer (online) and counters.

        :param k: the member
        :return: a model of the fleet's class (``DQN``, ``DoubleDQN``, ``DBRM``, ``PNormDBRM``, ``DSBRM``) to predict
            with, evaluate, save or train on
        """
        if not 0 <= k < self.n_members:
            raise IndexError(f"member {k} out of range: the fleet has {self.n_members} members")
        variant, seed = self.members[k]
        model = self.algo_class(
            self.policy,
            make_member_env(self.env_id, self.noise_levels[k], self.max_episode_steps),
            seed=seed,
            device=self.device,
            **self.variant_kwargs[variant],
        )
        self.q_net.store_member(k, model.q_net)
        if self.q_target is not None:
            self.q_target.store_member(k, model.q_net_target)
        optimizer = model.policy.optimizer
        if self.optimizer.step_count > 0:
            fused = bool(optimizer.defaults.get("fused"))
            for param, param_state in zip(model.q_net.parameters(), self.optimizer.member_state(k), strict=True):
                step_device = param.device if fused else th.device("cpu")
                optimizer.state[param] = {
                    "step": param_state["step"].to(dtype=th.float32, device=step_device),
                    "exp_avg": param_state["exp_avg"].to(param.device),
                    "exp_avg_sq": param_state["exp_avg_sq"].to(param.device),
                }
        if self.buffer is not None and self.mode == "online":
            arrays = self.buffer.member_arrays(k)
            n = len(arrays["actions"])
            replay = model.replay_buffer
            assert replay is not None
            replay.observations[:n, 0] = arrays["observations"]
            replay.next_observations[:n, 0] = arrays["next_observations"]
            replay.actions[:n, 0, 0] = arrays["actions"]
            replay.rewards[:n, 0] = arrays["rewards"]
            replay.dones[:n, 0] = arrays["dones"]
            if isinstance(replay, DoubleSampleReplayBuffer):
                # stored as read (timeouts 0): the termination the target sees, as for the first sample
                replay.second_next_observations[:n, 0] = arrays["second_next_observations"]
                replay.second_rewards[:n, 0] = arrays["second_rewards"]
                replay.second_dones[:n, 0] = arrays["second_dones"]
            replay.pos, replay.full = n % replay.buffer_size, n == replay.buffer_size
        model.num_timesteps = self.num_timesteps
        model._n_updates = self.n_updates
        model.exploration_rate = self.exploration_rate
        if self.algo in Q_LEARNING:
            model._n_calls = self._n_calls
        return model

    def save(self, path: str | os.PathLike) -> list[Path]:
        """
        Save every member as an SB3 zip (``<path>/<name>.zip``), loadable by its class's ``load`` (``DSBRM.load``, ...).

        :param path: the folder
        :return: the files written
        """
        folder = Path(path)
        folder.mkdir(parents=True, exist_ok=True)
        written = []
        for k, name in enumerate(self.names):
            file = folder / f"{name}.zip"
            self.member(k).save(file)
            written.append(file)
        members = [
            {"name": name, "seed": seed, "noise_level": noise, **{key: values[variant] for key, values in self.vary.items()}}
            for name, (variant, seed), noise in zip(self.names, self.members, self.noise_levels, strict=True)
        ]
        described = {"algo": self.algo, "env": self.env_id, "members": members}
        (folder / "fleet.json").write_text(json.dumps(described, indent=2, default=str) + "\n")
        return written

    def replay_action_gaps(self, chunk: int = 4_096) -> np.ndarray:
        """
        Each member's mean action gap (max_a Q minus the second largest) over its replay buffer's observations.

        :param chunk: observations per forward pass
        :return: shape (K,)
        """
        assert self.buffer is not None, "the fleet has no replay buffer yet"
        size = self.buffer.size()
        total = th.zeros(self.n_members, dtype=th.float64, device=self.device)
        for start in range(0, size, chunk):
            q = self.q_values(self.buffer.data[:, start : start + chunk, : self.buffer.obs_dim])
            top2 = q.topk(2, dim=2).values
            total += (top2[..., 0] - top2[..., 1]).sum(dim=1).double()
        return (total / max(size, 1)).cpu().numpy()

    def close(self) -> None:
        """Close the environments and log files."""
        self.env.close()
        self.logs.close()
