"""
A fleet's end-of-run restore of each member's best checkpoint: OpenAI Baselines ``deepq.learn``'s ``checkpoint_freq``
per member, as :class:`~sb3_dbrm.callbacks.RestoreBestCheckpoint` does it for one SB3 model (the rule, one per
member: :class:`~sb3_dbrm.common.best_checkpoint.BestTrainingReward`); the online loop calls it in
:mod:`sb3_dbrm.fleet.restore`.

After every online step (its updates done) each member's ended episode, if any, joins its returns; at a check step a
member whose mean beats its best so far has its Q-network (and target network) copied aside; when the run ends,
before its last evaluation, every member that saved one gets it back. Offline runs have no training episodes, and
no restore.
"""

from typing import Any

import numpy as np
import torch as th

from sb3_dbrm.common.best_checkpoint import BestTrainingReward
from sb3_dbrm.fleet.networks import StackedQNetwork


class _KeptWeights:
    """A copy of a stacked network's parameters, laid out as its storage, that members are copied to and from."""

    def __init__(self, network: StackedQNetwork) -> None:
        self.live = network.stacked_parameters()
        self.storage = network.storage.detach().clone()
        self.kept = [self.storage.as_strided(p.shape, p.stride(), p.storage_offset()) for p in self.live]

    @th.no_grad()
    def keep(self, members: th.Tensor) -> None:
        for live, kept in zip(self.live, self.kept, strict=True):
            kept[members] = live[members]

    @th.no_grad()
    def restore(self, members: th.Tensor) -> None:
        for live, kept in zip(self.live, self.kept, strict=True):
            live[members] = kept[members]


class MemberBestCheckpoints:
    """
    Each member's deepq restore: its rule and the weights of its last save.

    :param q_net: the members' Q-networks
    :param q_target: their target networks (Q-learning), or ``None``
    :param check_freq: steps between checks (deepq's ``checkpoint_freq``)
    :param learning_starts: no check at a step ``t <= learning_starts``
    """

    def __init__(self, q_net: StackedQNetwork, q_target: StackedQNetwork | None, check_freq: int, learning_starts: int):
        self.check_freq, self.learning_starts = int(check_freq), int(learning_starts)
        self.weights = [_KeptWeights(network) for network in (q_net, q_target) if network is not None]
        self.n_members = q_net.n_members
        self.reset()

    def reset(self) -> None:
        """Forget every episode and save (a new run starts)."""
        self.rules = [BestTrainingReward(self.check_freq, self.learning_starts) for _ in range(self.n_members)]
        self.saved = np.zeros(self.n_members, dtype=bool)
        self.saved_steps = np.full(self.n_members, -1, dtype=np.int64)

    def observe(self, step: int, ended: np.ndarray, returns: list[float]) -> None:
        """
        A step is done (its updates too): the episodes it ended, then deepq's check if ``step`` is a check step.

        :param step: the step, counted from 0
        :param ended: (K,) whether each member's episode ended at this step
        :param returns: the returns of those episodes, in member order
        """
        for member, episode_return in zip(np.flatnonzero(ended), returns, strict=True):
            self.rules[member].add_episode(episode_return)
        if step <= self.learning_starts or step % self.check_freq != 0:
            return
        better = np.array([rule.check(step) for rule in self.rules])
        if better.any():
            members = th.as_tensor(np.flatnonzero(better), device=self.weights[0].storage.device)
            for weights in self.weights:
                weights.keep(members)
            self.saved |= better
            self.saved_steps[better] = step

    def restore(self) -> None:
        """Every member that saved gets the weights of its last save back (the others keep theirs)."""
        if self.saved.any():
            members = th.as_tensor(np.flatnonzero(self.saved), device=self.weights[0].storage.device)
            for weights in self.weights:
                weights.restore(members)

    @property
    def best(self) -> list[float | None]:
        """Each member's best mean training return, rounded as deepq rounds it (``None``: none saved)."""
        return [rule.best for rule in self.rules]

    def state_dict(self) -> dict[str, Any]:
        """The state, for the fleet's checkpoints."""
        return {
            "rules": [rule.state_dict() for rule in self.rules],
            "saved": self.saved.copy(),
            "saved_steps": self.saved_steps.copy(),
            "weights": [weights.storage.clone() for weights in self.weights],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """
        Restore the state :meth:`state_dict` gave.

        :param state: the state
        """
        for rule, rule_state in zip(self.rules, state["rules"], strict=True):
            rule.load_state_dict(rule_state)
        self.saved, self.saved_steps = np.array(state["saved"]), np.array(state["saved_steps"])
        for weights, storage in zip(self.weights, state["weights"], strict=True):
            weights.storage.copy_(storage)
