from typing import Any, TypeVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_dbrm.common.buffers import DoubleSampleReplayBuffer, DoubleSampleReplayBufferSamples
from sb3_dbrm.common.residuals import bellman_residuals, joint_q_values
from sb3_dbrm.dbrm.dbrm import DBRM
from sb3_dbrm.dbrm.policies import DBRMPolicy
from sb3_dbrm.wrappers.double_sample import DoubleSampleWrapper

SelfDSBRM = TypeVar("SelfDSBRM", bound="DSBRM")


class DSBRM(DBRM):
    """
    Bellman residual minimization with double sampling (DSBRM; Baird 1995, thesis Section 3.2)

    Each transition carries two next states s' and s'' drawn independently from the same (s, a), with their
    rewards and terminations, and the loss is ``mean δ'·δ''``, δ' the residual with s' and δ'' with s'', the
    gradient flowing through both. Since E[δ'·δ'' | s, a] = (f(s, a) - (Tf)(s, a))², this is an unbiased
    estimate of the squared Bellman error and of its gradient: the variance term of thesis Eq. 3.3, which
    DBRM's ``mean δ²`` carries under stochastic dynamics, cancels. With deterministic dynamics s'' = s' and
    DSBRM's update is DBRM's.

    The second sample comes from :class:`~sb3_dbrm.wrappers.DoubleSampleWrapper`, which DSBRM puts around
    every env it is given that is not a ``VecEnv`` (inside ``Monitor``); a ``VecEnv`` must be built from envs
    wrapped in it. The replay buffer is :class:`~sb3_dbrm.common.buffers.DoubleSampleReplayBuffer` (or a
    subclass). Not supported, each a ``ValueError``: ``n_steps > 1``, other replay buffers (``HerReplayBuffer``)
    and dict observation spaces.

    Takes DBRM's parameters and defaults (see :class:`sb3_dbrm.DBRM`; the thesis's settings are
    ``**sb3_dbrm.common.thesis.THESIS_HYPERPARAMS``) except ``loss``:
    the objective is the product of two residuals, which has no Huber version that stays unbiased.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The learning rate, it can be a function
        of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: must be ``None``: DSBRM has no target network to soft-update
    :param gamma: the discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment
        during the rollout.
    :param replay_buffer_class: ``None`` (:class:`~sb3_dbrm.common.buffers.DoubleSampleReplayBuffer`) or a subclass of it
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation
        (``handle_timeout_termination=False`` treats time-limit truncations as terminal).
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
    :param n_steps: must be 1: an n-step return's second sample needs an independent continuation of n steps
    :param target_update_interval: must be ``None``: DSBRM has no target network to update
    :param exploration_fraction: fraction of entire training period over which the exploration rate is reduced
    :param exploration_initial_eps: initial value of random action probability
    :param exploration_final_eps: final value of random action probability
    :param max_grad_norm: The maximum value for the gradient clipping
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param residual_weight: β in [0, 1] of Baird's residual algorithm: the gradient through both next-state
        terms is scaled by β. 1 is DSBRM; below 1 the gradient is no longer that of the Bellman error.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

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
        residual_weight: float = 1.0,
        _init_setup_model: bool = True,
    ) -> None:
        if n_steps != 1:
            raise ValueError(
                f"DSBRM does not support n-step returns (n_steps={n_steps!r}): the second sample of an n-step "
                "return would need an independent continuation of n steps; use n_steps=1"
            )
        if replay_buffer_class is not None and not issubclass(replay_buffer_class, DoubleSampleReplayBuffer):
            raise ValueError(
                f"DSBRM needs a replay buffer that stores second samples: replay_buffer_class must be None or a "
                f"subclass of DoubleSampleReplayBuffer, got {replay_buffer_class.__name__}"
            )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            replay_buffer_class=replay_buffer_class or DoubleSampleReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            target_update_interval=target_update_interval,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            loss="squared",
            residual_weight=residual_weight,
            _init_setup_model=False,
        )
        if isinstance(getattr(self, "observation_space", None), spaces.Dict):  # no env: no space yet
            raise ValueError("DSBRM does not support Dict observation spaces (DoubleSampleReplayBuffer stores arrays)")
        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        # The second sample is drawn below Monitor, so that the episode statistics see only the first
        if not isinstance(env, VecEnv) and not is_wrapped(env, DoubleSampleWrapper):
            env = DoubleSampleWrapper(env)
        return DBRM._wrap_env(env, verbose, monitor_wrapper)

    def _batch_loss(self, replay_data: DoubleSampleReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor]:  # type: ignore[override]
        """
        The double-sampling objective on one batch, with δ' (the residual DBRM sees) and Q(s, a).

        :param replay_data: the batch, with its second samples
        :return: ``(loss, delta, current_q)``: mean δ'·δ'', δ' and Q(s, a), each of shape (batch, 1)
        """
        # Q(s, ·), Q(s', ·) and Q(s'', ·) of the same online network f, in one forward pass
        both_next = th.cat([replay_data.next_observations, replay_data.second_next_observations])
        q_values, next_q_values = joint_q_values(self.q_net, replay_data.observations, both_next)
        next_q, second_next_q = next_q_values.chunk(2)
        current_q = th.gather(q_values, dim=1, index=replay_data.actions.long())
        # δ' = f(s,a) - r' - γ max_a' f(s',a') and δ'' with (r'', s''), both with the gradient through the max
        delta = bellman_residuals(current_q, next_q, replay_data, self.gamma, self.residual_weight)
        second_delta = bellman_residuals(
            current_q, second_next_q, replay_data.second_sample(), self.gamma, self.residual_weight
        )
        # E[δ'·δ'' | s, a] = (f(s,a) - (Tf)(s,a))²: s' and s'' independent, the variance term of Eq. 3.3 cancels
        loss = (delta * second_delta).mean()
        return loss, delta, current_q

    def learn(
        self: SelfDSBRM,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DSBRM",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDSBRM:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
