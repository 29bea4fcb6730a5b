"""
A fleet's checkpoints: the whole state of a run, written atomically (:mod:`sb3_dbrm.fleet.checkpoint_files`), and the
resume from it, refused for another fleet or another run.
"""

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any

from sb3_dbrm.fleet.checkpoint_files import load_state, save_state
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.progress import write_progress
from sb3_dbrm.fleet.update import FleetUpdate

CHECKPOINT_FILE = "fleet_checkpoint.pt"
CHECKPOINT_VERSION = 1


class FleetCheckpoints(FleetUpdate):
    """Checkpoints of a run and the resume from them."""

    @property
    def elapsed_seconds(self) -> float:
        """Wall-clock seconds of this fleet's work: since it was made, plus those of the attempts it resumed from."""
        return self.seconds_before + time.perf_counter() - self._made_at

    def fingerprint(self) -> str:
        """A digest of what defines the fleet (algorithm, env, members, hyperparameters): a checkpoint must match it."""
        described = {
            "algo": self.algo,
            "env": self.env_id,
            "seeds": self.seeds,
            "noise": self.noise_levels,
            "names": self.names,
            "variants": self.variant_kwargs,
            **({"max_episode_steps": self.max_episode_steps} if self.max_episode_steps is not None else {}),
            **({"best_checkpoint_freq": self.best_checkpoint_freq} if self.best_checkpoint_freq is not None else {}),
        }
        return hashlib.sha256(json.dumps(described, sort_keys=True, default=repr).encode()).hexdigest()[:16]

    def save_checkpoint(self, checkpoint_dir: str | os.PathLike) -> Path:
        """
        Write the whole state of the run (weights, Adam, buffers, generators, envs, schedules, logs, evaluations).

        Atomic: a kill leaves the previous checkpoint or the new one, never a partial file.

        :param checkpoint_dir: the folder
        :return: the checkpoint's path
        """
        assert self.buffer is not None and self.mode is not None, "a checkpoint is written during a run"
        seconds = self.elapsed_seconds
        state = {
            "version": CHECKPOINT_VERSION,
            "fingerprint": self.fingerprint(),
            "mode": self.mode,
            "total": self._total,
            "num_timesteps": self.num_timesteps,
            "n_updates": self.n_updates,
            "n_calls": self._n_calls,
            "exploration_rate": self.exploration_rate,
            "q_net": self.q_net.state_dict(),
            "q_target": None if self.q_target is None else self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "streams": self.streams.state_dict(),
            "buffer": self.buffer.state_dict() if self.mode == "online" else None,
            "logs": self.logs.state_dict(),
            "train_stats": (self._train_stats, self._train_stats_count, self._dqn_residual, self._dqn_residual_count),
            "terminations": self.terminations,
            "evaluation": self._evaluation_state,
            "second_noise": None if self._second_noise is None else self._second_noise.get_state(),
            "seconds": seconds,
        }
        if self.best_checkpoints is not None:
            state["best_checkpoints"] = self.best_checkpoints.state_dict()
        if self.mode == "online":
            state["env"] = self.env.get_state()
            state["episode"] = (self._observations, self._episode_returns, self._episode_lengths)
        folder = Path(checkpoint_dir)
        # atomic, the checkpoint it replaces kept beside it (fleet_checkpoint.pt.prev)
        path = save_state(state, folder / CHECKPOINT_FILE)
        # what a plan reads, without the buffers
        write_progress(folder, self.mode, self.num_timesteps, self._total, seconds)
        return path

    @property
    def _evaluation_state(self) -> dict | None:
        evaluation = self._evaluation
        if evaluation is None:
            return None
        return {"eval_timesteps": evaluation.eval_timesteps, "evaluations": evaluation.evaluations}

    def _try_resume(self, checkpoint_dir: Any, mode: str, total: int, evaluation: FleetEvaluation | None) -> bool:
        self._total, self._evaluation = total, evaluation
        if checkpoint_dir is None or not (Path(checkpoint_dir) / CHECKPOINT_FILE).exists():
            return False
        # a file that cannot be read is an error naming it, never a fresh start
        state = load_state(Path(checkpoint_dir) / CHECKPOINT_FILE, map_location=self.device)
        if state.get("version") != CHECKPOINT_VERSION or state["fingerprint"] != self.fingerprint():
            raise ValueError(f"{checkpoint_dir} holds the checkpoint of another fleet: use another checkpoint_dir")
        if state["mode"] != mode or state["total"] != total:
            raise ValueError(
                f"{checkpoint_dir} holds a checkpoint of a {state['mode']} run of {state['total']} steps, "
                f"not of this {mode} run of {total}"
            )
        if (state["evaluation"] is None) != (evaluation is None):
            raise ValueError("resume with the same evaluation as the checkpointed run (or none if it had none)")
        self.num_timesteps, self.n_updates = int(state["num_timesteps"]), int(state["n_updates"])
        self._n_calls, self.exploration_rate = int(state["n_calls"]), float(state["exploration_rate"])
        self.q_net.load_state_dict(state["q_net"])
        if self.q_target is not None:
            self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.streams.load_state_dict(state["streams"])
        if self._second_noise is not None:
            self._second_noise.set_state(state["second_noise"])
        if mode == "online":
            assert self.buffer is not None
            self.buffer.load_state_dict(state["buffer"])
            self.env.set_state(state["env"])
            self._observations, self._episode_returns, self._episode_lengths = state["episode"]
        self.logs.load_state_dict(state["logs"])
        self._train_stats, self._train_stats_count, self._dqn_residual, self._dqn_residual_count = state["train_stats"]
        self.terminations = state["terminations"]
        if self.best_checkpoints is not None:  # the fingerprint says the checkpoint has them
            self.best_checkpoints.load_state_dict(state["best_checkpoints"])
        self.seconds_before = float(state.get("seconds", 0.0))  # 0 in a checkpoint written before it was kept
        if evaluation is not None:
            evaluation.eval_timesteps = list(state["evaluation"]["eval_timesteps"])
            evaluation.evaluations = state["evaluation"]["evaluations"]
        self.start_time = time.time()
        return True
