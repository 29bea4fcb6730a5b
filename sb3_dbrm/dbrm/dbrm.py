import copy
from typing import Any, ClassVar, TypeVar

import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    DictReplayBufferSamples,
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    Schedule,
)
from stable_baselines3.common.utils import LinearSchedule

from sb3_dbrm.common import checks
from sb3_dbrm.common.heads import QHeadPolicy
from sb3_dbrm.common.losses import huber_loss, squared_loss
from sb3_dbrm.common.residuals import bellman_residuals, joint_q_values
from sb3_dbrm.common.thesis import DEFAULTS_STUDY_HYPERPARAMS
from sb3_dbrm.dbrm.policies import CnnPolicy, DBRMPolicy, MlpPolicy, MultiInputPolicy

SelfDBRM = TypeVar("SelfDBRM", bound="DBRM")

# DBRM's default network, chosen by the defaults study (docs/defaults.md): the thesis's 64-64 tanh trunk with a
# dueling split, V and A one linear layer each, initialized as Baselines' deepq initializes its streams (glorot-uniform
# weights, zero biases). Used when ``policy_kwargs`` is None; the thesis's network is THESIS_HYPERPARAMS["policy_kwargs"].
DEFAULT_POLICY_KWARGS: dict[str, Any] = DEFAULTS_STUDY_HYPERPARAMS["policy_kwargs"]

LOSSES = ("squared", "huber")


class DBRM(DQN):
    """
    Deterministic Bellman Residual Minimization (DBRM)

    Q-learning's update with the gradient flowing through ``max_a' f(s', a')`` of the same online
    network: gradient descent on the empirical Bellman residual L_D(f; f) (thesis Eq. 3.1/3.2).
    There is no target network. Sound without double sampling when the dynamics are (nearly)
    deterministic (thesis Proposition 3.1).

    Everything DQN supports works the same (replay buffers, n-step returns, VecNormalize, HER,
    schedules, callbacks). The defaults are the thesis's training settings (Section 4.1: Adam 5e-4, buffer 50 000,
    γ 0.99, learning after 1 000 steps, one update per step, squared loss) with three changes chosen by the
    pre-registered defaults study (``docs/defaults.md``, stages 1 and 2): a dueling Q-head on the thesis's 64-64 tanh
    trunk, ε-greedy from 1.0 to 0.02 over the first 10% of the run (Baselines deepq's schedule) instead of 0.1 to 0.02
    over all of it, and minibatches of 128 instead of 32. At the thesis's own settings DBRM seldom learns Acrobot-v1;
    they are one argument away: ``DBRM("MlpPolicy", env, **sb3_dbrm.common.thesis.THESIS_HYPERPARAMS)``.
    ``residual_weight`` stays 1: this is DBRM, not a residual algorithm.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function
        of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: must be ``None``: DBRM has no target network to soft-update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment
        during the rollout.
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
        (``handle_timeout_termination=False`` treats time-limit truncations as terminal).
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
    :param n_steps: When n_step > 1, uses n-step returns (with the NStepReplayBuffer) in the residual.
    :param target_update_interval: must be ``None``: DBRM has no target network to update
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation. ``None`` (the default) builds
        :data:`DEFAULT_POLICY_KWARGS`, the defaults study's network: a 64-64 tanh trunk with a dueling head. A dict
        replaces it as a whole, the policy's own defaults filling what it leaves out (64-64 tanh, no head): the
        thesis's network is ``dict(net_arch=[64, 64], activation_fn=nn.Tanh)``
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param loss: ``"squared"`` (mean δ², the thesis's choice) or ``"huber"`` (smooth L1 on δ)
    :param residual_weight: β in [0, 1] of Baird's residual algorithm: the gradient through the next-state
        term is scaled by β. 1 is DBRM, 0 is the semi-gradient update without a target network.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: DBRMPolicy
    # the network DBRM builds when ``policy_kwargs`` is None (docs/defaults.md)
    default_policy_kwargs: ClassVar[dict[str, Any]] = DEFAULT_POLICY_KWARGS
    # the training statistics accumulated on the device between log dumps (_reset_train_stats)
    _train_stats: th.Tensor
    _train_stats_count: int
    _first_nonfinite_update: th.Tensor

    def __init__(
        self,
        policy: str | type[DBRMPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-4,
        buffer_size: int = 50_000,
        learning_starts: int = 1_000,
        batch_size: int = 128,
        tau: float | None = None,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int | None = None,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.02,
        max_grad_norm: float = 10,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        loss: str = "squared",
        residual_weight: float = 1.0,
        _init_setup_model: bool = True,
    ) -> None:
        for name, value in (("tau", tau), ("target_update_interval", target_update_interval)):
            if value is not None:
                raise ValueError(
                    f"{type(self).__name__} has no target network: `{name}` must be None (got {value!r}). "
                    "Use DQN for a target network, or residual_weight=0 for the semi-gradient update."
                )
        if policy_kwargs is None and self._takes_default_network(policy):
            policy_kwargs = copy.deepcopy(self.default_policy_kwargs)
        self.loss = checks.choice("loss", loss, LOSSES)
        self.residual_weight = checks.probability("residual_weight", residual_weight)
        # Every value is checked (and NumPy numbers made Python's) before SB3 sees it
        checked = checks.check_dqn_params(
            dict(
                learning_rate=learning_rate,
                buffer_size=buffer_size,
                learning_starts=learning_starts,
                batch_size=batch_size,
                gamma=gamma,
                train_freq=train_freq,
                gradient_steps=gradient_steps,
                replay_buffer_kwargs=replay_buffer_kwargs,
                replay_buffer_class=replay_buffer_class,
                optimize_memory_usage=optimize_memory_usage,
                n_steps=n_steps,
                exploration_fraction=exploration_fraction,
                exploration_initial_eps=exploration_initial_eps,
                exploration_final_eps=exploration_final_eps,
                max_grad_norm=max_grad_norm,
                stats_window_size=stats_window_size,
                policy_kwargs=policy_kwargs,
                verbose=verbose,
                seed=seed,
            )
        )
        super().__init__(
            policy,
            env,
            tensorboard_log=tensorboard_log,
            device=device,
            _init_setup_model=False,
            **checked,
        )
        self.tau = None  # type: ignore[assignment]
        self.target_update_interval = None  # type: ignore[assignment]
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def _takes_default_network(cls, policy: str | type[BasePolicy]) -> bool:
        # the default network is a Q-head option set: only for the policies that take Q-head options
        policy_class = cls.policy_aliases.get(policy) if isinstance(policy, str) else policy
        return isinstance(policy_class, type) and issubclass(policy_class, QHeadPolicy)

    def _setup_model(self) -> None:
        OffPolicyAlgorithm._setup_model(self)
        self._create_aliases()
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps,
            self.exploration_final_eps,
            self.exploration_fraction,
        )
        self._reset_train_stats()

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        # Listed once: clip_grad_norm_ would otherwise walk the module tree on every update
        self._clipped_parameters = list(self.policy.parameters())

    def _on_step(self) -> None:
        # No target network to update: only the exploration schedule moves.
        self._n_calls += 1
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _residual_loss(self, delta: th.Tensor) -> th.Tensor:
        """
        The objective on a batch of residuals δ.

        :param delta: Bellman residuals of shape (batch, 1)
        :return: scalar loss
        """
        if self.loss == "huber":
            return huber_loss(delta.reshape(-1))
        # L_D(f; f) = mean δ² (thesis Eq. 2.4 with f' = f)
        return squared_loss(delta.reshape(-1))

    def _batch_loss(
        self, replay_data: ReplayBufferSamples | DictReplayBufferSamples
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        The objective on one sampled batch, with the residuals and the Q-values it came from.

        :param replay_data: the batch
        :return: ``(loss, delta, current_q)``: the scalar loss, δ and Q(s, a), each δ and Q of shape (batch, 1)
        """
        # Q(s, ·) and Q(s', ·) of the same online network f, in one forward pass
        q_values, next_q_values = joint_q_values(self.q_net, replay_data.observations, replay_data.next_observations)
        # Retrieve the q-values for the actions from the replay buffer
        current_q = th.gather(q_values, dim=1, index=replay_data.actions.long())
        # δ = f(s,a) - r - γ max_a' f(s',a'), gradient through both terms (β-weighted on the second)
        delta = bellman_residuals(current_q, next_q_values, replay_data, self.gamma, self.residual_weight)
        return self._residual_loss(delta), delta, current_q

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update learning rate according to schedule
        self._update_learning_rate(self.policy.optimizer)

        for step in range(gradient_steps):
            # Sample replay buffer
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            loss, delta, current_q = self._batch_loss(replay_data)

            # Optimize the policy
            self.policy.optimizer.zero_grad()
            loss.backward()
            # Clip gradient norm
            th.nn.utils.clip_grad_norm_(self._clipped_parameters, self.max_grad_norm, foreach=True)
            self.policy.optimizer.step()

            # Accumulated on the device: read back once per log dump, not once per update
            with th.no_grad():
                self._train_stats += th.stack((loss, delta.square().mean(), current_q.mean()))
                # the number of the first update whose loss is not finite (-1: none yet), also without a read-back
                first = (self._first_nonfinite_update < 0) & ~loss.isfinite()
                self._first_nonfinite_update = th.where(first, self._n_updates + step + 1, self._first_nonfinite_update)
        self._train_stats_count += gradient_steps

        # Increase update counter
        self._n_updates += gradient_steps
        # Recorded at every call, as DQN does (the loss statistics wait for the log dump)
        self.logger.record("train/n_updates", self._n_updates)

    def _reset_train_stats(self) -> None:
        self._train_stats = th.zeros(3, device=self.device)
        self._train_stats_count = 0
        self._first_nonfinite_update = th.full((), -1, dtype=th.long, device=self.device)

    def check_finite(self) -> None:
        """
        Stop a training whose loss or parameters have become NaN or infinite, naming the update.

        Called at every log dump and at the end of :meth:`learn`: one read-back from the device, never one per update.

        :raises FloatingPointError: naming the first update with a non-finite loss, or the last update if only the
            parameters are non-finite
        """
        if self._train_stats_count == 0:
            return
        first = int(self._first_nonfinite_update)
        if first < 0 and th.stack([param.isfinite().all() for param in self._clipped_parameters]).all():
            return
        name = type(self).__name__
        where = (
            f"the loss is not finite at update {first}"
            if first >= 0
            else f"the parameters are not finite after update {self._n_updates}"
        )
        raise FloatingPointError(
            f"{name} stopped: {where} (of {self._n_updates}, {self.num_timesteps} timesteps). Look for NaN or infinite "
            "rewards or observations in the data, or lower learning_rate or max_grad_norm."
        )

    def record_train_stats(self) -> None:
        """
        Record (in the logger, for its next dump) the means of the training statistics since the last call.

        Called by ``dump_logs``; callbacks that dump the logger themselves call it first. A non-finite loss or
        parameter stops the training here (:meth:`check_finite`).
        """
        if self._train_stats_count > 0:
            self.check_finite()
            loss, residual, q_mean = (self._train_stats / self._train_stats_count).tolist()
            self.logger.record("train/loss", loss)
            # mean δ² with the online network on both sides: the same definition as BellmanResidualCallback
            self.logger.record("train/bellman_residual", residual)
            self.logger.record("train/q_mean", q_mean)
            self._reset_train_stats()
        self.logger.record("train/n_updates", self._n_updates)

    def dump_logs(self) -> None:
        self.record_train_stats()
        super().dump_logs()

    def learn(
        self: SelfDBRM,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DBRM",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDBRM:
        super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
        # the updates since the last log dump
        self.check_finite()
        return self

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "_train_stats",
            "_train_stats_count",
            "_first_nonfinite_update",
            "_clipped_parameters",
        ]
