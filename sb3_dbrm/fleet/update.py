"""
A fleet's update: every member's loss on its own batch, the backward pass (by hand or by autograd), each member's
gradient clipped by its own norm, one Adam step, DQN's target network, the training statistics and their logs.
"""

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_dbrm.common.losses import huber_loss, power_mean_loss, squared_loss
from sb3_dbrm.common.residuals import bellman_residuals
from sb3_dbrm.fleet.buffers import FleetBatch, FleetDoubleBatch
from sb3_dbrm.fleet.networks import clip_member_grad_norms
from sb3_dbrm.fleet.settings import DQN_RESIDUAL_EVERY, FleetSettings


class FleetUpdate(FleetSettings):
    """The gradient step of every member, as its SB3 class's ``train()`` makes it."""

    def member_losses(self, batch: FleetBatch | FleetDoubleBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        Each member's objective on its own batch, as its SB3 class's ``train()`` computes it.

        :param batch: one minibatch per member (with its second samples for DSBRM)
        :return: ``(losses (K,), δ (K, B), Q(s, a) (K, B, 1))``; DSBRM's δ is δ', the residual with s'
        """
        b = batch.actions.shape[1]
        if self.q_target is None:
            # Q(s, ·), Q(s', ·) (and Q(s'', ·)) of the same online network f, in one forward pass (joint_q_values)
            second = [batch.second_next_observations] if isinstance(batch, FleetDoubleBatch) else []
            q_all = self.q_net(th.cat([batch.observations, batch.next_observations, *second], dim=1))
            q_values, next_q_values = q_all[:, :b], q_all[:, b : 2 * b]
        else:
            with th.no_grad():
                next_q_values = self.q_target(batch.next_observations)
                if self.algo == "double_dqn":
                    # Double DQN: the online network picks a' = argmax Q(s', ·), the target network values it
                    next_q_values = next_q_values.gather(2, self.q_net(batch.next_observations).argmax(dim=2, keepdim=True))
            q_values = self.q_net(batch.observations)
        current_q = q_values.gather(2, batch.actions)
        delta = self._residuals(current_q, next_q_values, batch)
        if isinstance(batch, FleetDoubleBatch):
            # δ'' with (r'', s''), the gradient through its max too, as DSBRM's _batch_loss
            second_delta = self._residuals(current_q, q_all[:, 2 * b :], batch.second_sample())
            # E[δ'·δ'' | s, a] = (f(s,a) - (Tf)(s,a))²: s' and s'' independent, the variance term of Eq. 3.3 cancels
            return (delta * second_delta).mean(dim=1), delta, current_q
        return self._objective(delta), delta, current_q

    def _residuals(self, current_q: th.Tensor, next_q_values: th.Tensor, batch: FleetBatch | FleetDoubleBatch) -> th.Tensor:
        """
        δ of every member's batch, by :func:`~sb3_dbrm.common.residuals.bellman_residuals`.

        :param current_q: Q(s, a), (K, B, 1)
        :param next_q_values: Q(s', ·) of the network bootstrapped from, (K, B, n_actions)
        :param batch: the batch (its first five fields: s, a, s', done, r)
        :return: δ, (K, B)
        """
        k, b = batch.actions.shape[:2]
        flat = ReplayBufferSamples(
            batch.observations.view(k * b, -1),
            batch.actions.view(k * b, 1),
            batch.next_observations.view(k * b, -1),
            batch.dones.view(k * b, 1),
            batch.rewards.view(k * b, 1),
        )
        beta = self._beta_rows if isinstance(self.residual_weight, th.Tensor) else self.residual_weight
        # δ = f(s,a) - r - γ max_a' f(s',a'): the one definition, shared with the SB3 classes
        delta = bellman_residuals(current_q.view(k * b, 1), next_q_values.reshape(k * b, -1), flat, self.gamma, beta)
        return delta.view(k, b)

    def _objective(self, delta: th.Tensor) -> th.Tensor:
        """Each member's loss from its residuals δ (K, B), as its SB3 class's ``train()`` computes it."""
        if self.loss == "huber":
            return huber_loss(delta)
        if isinstance(self.p, th.Tensor):
            losses = delta.new_empty(delta.shape[0])
            for p, members in self._p_groups:
                rows = delta.index_select(0, members)
                losses = losses.index_copy(0, members, squared_loss(rows) if p == 2.0 else power_mean_loss(rows, p))
            return losses
        if self.algo == "pnorm_dbrm" and self.p != 2.0:
            return power_mean_loss(delta, self.p)
        return squared_loss(delta)

    def _backprop_losses(self, batch: FleetBatch | FleetDoubleBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :meth:`member_losses` and its backward pass by hand (:mod:`sb3_dbrm.fleet.backprop`): the same gradient.

        δ's value is computed as :func:`bellman_residuals` computes it; d loss / d δ comes from autograd on the
        (K, B) residuals; d δ / d Q is 1 at (s, a) and -γ (1 - done) β at (s', argmax) (the index ``max``'s own
        backward routes to). DSBRM's d loss / d δ' is δ'' / B and d loss / d δ'' is δ' / B, each routed the same
        way through its own next state.
        """
        assert self._backprop is not None
        k, b = batch.actions.shape[:2]
        two_sided = self.q_target is None  # DBRM: Q(s, ·) and Q(s', ·) of the online network in one pass
        # Double DQN needs the online network's Q(s', ·) too (no gradient flows through it)
        both = two_sided or self.algo == "double_dqn"
        double_batch = batch if isinstance(batch, FleetDoubleBatch) else None  # DSBRM: Q(s'', ·) in the same pass
        double = double_batch is not None
        inputs = self._backprop.inputs((3 if double else 2 if both else 1) * b, batch.observations)
        inputs[:, :b].copy_(batch.observations)
        if both:
            inputs[:, b : 2 * b].copy_(batch.next_observations)
        if double_batch is not None:
            inputs[:, 2 * b :].copy_(double_batch.second_next_observations)
        q_all = self._backprop.forward()
        q_values = q_all[:, :b]
        if two_sided:
            next_max, next_argmax = q_all[:, b : 2 * b].max(dim=2, keepdim=True)
        else:
            assert self._target_pass is not None
            self._target_pass.inputs(b, batch.next_observations).copy_(batch.next_observations)
            target_next = self._target_pass.forward()
            if self.algo == "double_dqn":
                next_max = target_next.gather(2, q_all[:, b:].argmax(dim=2, keepdim=True))
            else:
                next_max = target_next.max(dim=2, keepdim=True).values
        current_q = q_values.gather(2, batch.actions)
        bootstrap = (1 - batch.dones) * self.gamma
        if two_sided:
            delta = (current_q - batch.rewards - bootstrap * next_max).view(k, b)
        else:
            # Q-learning's δ in the order SB3's DQN computes it, Q - (r + γ (1 - done) max Q'): the same bits
            delta = (current_q - (batch.rewards + bootstrap * next_max)).view(k, b)
        if double_batch is not None:
            second_max, second_argmax = q_all[:, 2 * b :].max(dim=2, keepdim=True)
            second_bootstrap = (1 - double_batch.second_dones) * self.gamma
            second_delta = (current_q - double_batch.second_rewards - second_bootstrap * second_max).view(k, b)
            # mean δ'·δ'': each residual's gradient is the other's value over B
            losses = (delta * second_delta).mean(dim=1)
            grad_delta, grad_second = (second_delta / b).unsqueeze(2), (delta / b).unsqueeze(2)
        elif self._loss_and_grad is not None:
            losses, grad_delta = self._loss_and_grad(delta)
            grad_delta = grad_delta.unsqueeze(2)
        else:  # a p-norm: autograd on the (K, B) residuals
            leaf = delta.detach().requires_grad_()
            losses = self._objective(leaf)
            (grad_delta,) = th.autograd.grad(losses.sum(), leaf)
            grad_delta = grad_delta.unsqueeze(2)
        grad_q = self._grad_q
        if grad_q is None or grad_q.shape != q_all.shape:
            grad_q = self._grad_q = th.zeros_like(q_all)
        else:
            grad_q.zero_()
        grad_q[:, :b].scatter_(2, batch.actions, grad_delta + grad_second if double else grad_delta)
        if two_sided:
            beta = self._beta_members if isinstance(self.residual_weight, th.Tensor) else self.residual_weight
            unit = isinstance(beta, float) and beta == 1.0
            grad_q[:, b : 2 * b].scatter_(2, next_argmax, -(grad_delta * (bootstrap if unit else bootstrap * beta)))
            if double:
                weight = second_bootstrap if unit else second_bootstrap * beta
                grad_q[:, 2 * b :].scatter_(2, second_argmax, -(grad_second * weight))
        self._backprop.backward(grad_q)
        return losses.detach(), delta, current_q

    def update(self, batch: FleetBatch | FleetDoubleBatch) -> None:
        """
        One gradient step of every member on its own batch: loss, backward, clipping by its own norm, Adam.

        :param batch: one minibatch per member (with its second samples for DSBRM)
        """
        if self._backprop is not None:
            losses, delta, current_q = self._backprop_losses(batch)
        else:
            losses, delta, current_q = self.member_losses(batch)
            assert self.q_net.grad_storage is not None
            self.q_net.grad_storage.zero_()
            # the members' parameters are disjoint: the gradient of the sum is each member's own gradient (autograd
            # accumulates it into the existing .grad views in place)
            losses.sum().backward()
        clip_member_grad_norms([param.grad for param in self._parameters], self.max_grad_norm)  # type: ignore[misc]
        self.optimizer.step()
        self.n_updates += 1
        with th.no_grad():
            self._train_stats += th.stack((losses, delta.square().mean(dim=1), current_q.mean(dim=(1, 2))))
            self._train_stats_count += 1
            if self.q_target is not None and self.n_updates % DQN_RESIDUAL_EVERY == 0:
                # train/bellman_residual as DBRM defines it: the online network on both sides
                next_online = self.q_net(batch.next_observations)
                k, b = batch.actions.shape[:2]
                flat = ReplayBufferSamples(
                    batch.observations,
                    batch.actions,
                    batch.next_observations,
                    batch.dones.view(k * b, 1),
                    batch.rewards.view(k * b, 1),
                )
                online_delta = bellman_residuals(current_q.view(k * b, 1), next_online.view(k * b, -1), flat, self.gamma)
                self._dqn_residual += online_delta.view(k, b).square().mean(dim=1)
                self._dqn_residual_count += 1

    def _sync_target(self) -> None:
        """DQN's target update (polyak with tau; tau = 1 copies), as SB3's ``polyak_update``."""
        assert self.q_target is not None and self.tau is not None
        self.q_target.copy_from(self.q_net, self.tau)

    def _train_scalars(self) -> dict[str, np.ndarray]:
        """The training statistics since the last dump (and reset them), as DBRM's ``record_train_stats``."""
        scalars: dict[str, np.ndarray] = {}
        if self._train_stats_count > 0:
            loss, residual, q_mean = (self._train_stats / self._train_stats_count).cpu().numpy()
            if not np.isfinite(loss).all():
                bad = [self.names[k] for k in np.flatnonzero(~np.isfinite(loss))]
                raise FloatingPointError(
                    f"the loss became non-finite for {len(bad)} member(s) ({', '.join(bad[:5])}) by update {self.n_updates}"
                )
            scalars["train/loss"] = loss
            scalars["train/q_mean"] = q_mean
            if self.q_target is None:
                scalars["train/bellman_residual"] = residual
            elif self._dqn_residual_count > 0:
                scalars["train/bellman_residual"] = (self._dqn_residual / self._dqn_residual_count).cpu().numpy()
        scalars["train/n_updates"] = np.full(self.n_members, float(self.n_updates))
        if self.n_updates > 0:
            scalars["train/learning_rate"] = np.array(self.learning_rates)
        self._reset_train_stats()
        return scalars

    def _dump(self, step: int, extra: dict[str, np.ndarray] | None = None) -> None:
        scalars = {**(extra or {}), **self._train_scalars()}
        if self.buffer is not None and self.mode == "online":
            scalars.update(self.logs.rollout_scalars())
            scalars["rollout/exploration_rate"] = np.full(self.n_members, self.exploration_rate)
            scalars["rollout/terminations"] = np.array([float(len(steps)) for steps in self.terminations])
        self.logs.dump(step, scalars)

    # ------------------------------------------------------------------ acting and evaluating

    def q_values(self, observations: th.Tensor) -> th.Tensor:
        """
        Q(s, ·) of every member (no gradient).

        :param observations: (K, n, obs_dim)
        :return: (K, n, n_actions)
        """
        with th.no_grad():
            return self.q_net(observations)
