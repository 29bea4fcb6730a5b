"""
K independent agents trained in lockstep in one process: each member is its SB3 algorithm, computed together.

At the thesis's settings an SB3 step costs about a millisecond, almost all of it per-operation overhead; a
fleet pays that overhead once for K members. Member k is exactly ``DQN`` / ``DoubleDQN`` / ``DBRM`` /
``PNormDBRM`` / ``DSBRM`` with the same hyperparameters (``tests/test_fleet.py`` and
``tests/test_fleet_dsbrm.py`` hold each update against the SB3 class's ``train()``): its own
seed, network initialization (SB3's, from ``th.manual_seed(seed)``), replay buffer, minibatch stream,
ε-greedy draws, gradient clipping by its own norm, Adam state and environment (and DSBRM's second samples, with
their own noise). What it shares with the others
is the clock: all members step, learn and are evaluated at the same timesteps.
"""

import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import ReplayBufferSamples, TrainFrequencyUnit
from stable_baselines3.common.utils import LinearSchedule, get_device

from sb3_dbrm.common.buffers import DoubleSampleReplayBuffer
from sb3_dbrm.common.heads import QHeadNetwork, QHeadPolicy
from sb3_dbrm.common.losses import huber_loss, power_mean_loss, squared_loss
from sb3_dbrm.common.residuals import bellman_residuals
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.dbrm import DBRM
from sb3_dbrm.double_dqn import DoubleDQN
from sb3_dbrm.dsbrm import DSBRM
from sb3_dbrm.fleet.backprop import StackedBackprop, huber_loss_and_grad, squared_loss_and_grad
from sb3_dbrm.fleet.backprop import supports as supports_backprop
from sb3_dbrm.fleet.buffers import FleetBatch, FleetDoubleBatch, FleetReplayBuffer, MemberStreams
from sb3_dbrm.fleet.checkpoint_files import load_state, save_state
from sb3_dbrm.fleet.envs import ActionNoise, BatchedFleetEnv, make_fleet_env
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.logs import MemberLogs
from sb3_dbrm.fleet.networks import StackedAdam, StackedHead, StackedQNetwork, clip_member_grad_norms, member_linears
from sb3_dbrm.fleet.progress import write_progress
from sb3_dbrm.offline.dataset import TransitionDataset
from sb3_dbrm.pnorm_dbrm import PNormDBRM
from sb3_dbrm.wrappers import RandomActionWrapper

SelfFleet = TypeVar("SelfFleet", bound="Fleet")

ALGORITHMS: dict[str, type[DQN]] = {
    "dqn": DQN,
    "double_dqn": DoubleDQN,
    "dbrm": DBRM,
    "pnorm_dbrm": PNormDBRM,
    "dsbrm": DSBRM,
}
# the algorithms with a target network (Huber loss, target synced every target_update_interval steps)
Q_LEARNING = ("dqn", "double_dqn")
# policy_kwargs of the Q-head (sb3_dbrm.common.heads): SB3's DQN takes them through QHeadPolicy
HEAD_KWARGS = ("dueling", "head_net_arch", "head_activation_fn", "head_init")
# the only hyperparameters that may differ between members; everything else is shared
VARY_KEYS = ("noise_level", "p", "residual_weight", "learning_rate")
SUPPORTED_HYPERPARAMS = (
    "learning_rate",
    "buffer_size",
    "learning_starts",
    "batch_size",
    "tau",
    "gamma",
    "train_freq",
    "gradient_steps",
    "replay_buffer_kwargs",
    "target_update_interval",
    "exploration_fraction",
    "exploration_initial_eps",
    "exploration_final_eps",
    "max_grad_norm",
    "stats_window_size",
    "policy_kwargs",
    "loss",
    "residual_weight",
    "p",
)
CHECKPOINT_FILE = "fleet_checkpoint.pt"
CHECKPOINT_VERSION = 1
# DQN's train/bellman_residual: estimated every this many updates, as BellmanResidualCallback's default
DQN_RESIDUAL_EVERY = 10


def make_member_env(env_id: str, noise_level: float = 0.0, max_episode_steps: int | None = None) -> gym.Env:
    """
    One member's environment as a single gymnasium env (for its SB3 model): ``env_id`` with its action noise.

    :param env_id: registered env id
    :param noise_level: probability of executing a uniformly random action
    :param max_episode_steps: time limit replacing the registered one; ``None`` keeps it
    :return: the env
    """
    env = gym.make(env_id) if max_episode_steps is None else gym.make(env_id, max_episode_steps=max_episode_steps)
    return RandomActionWrapper(env, noise_level) if noise_level > 0 else env


class Fleet:
    """
    K members of one algorithm on one environment, trained in lockstep: ``len(seeds)`` seeds of each variant.

    ``vary`` gives per-member values of :data:`VARY_KEYS` as lists of one length V (zipped: variant i takes
    the i-th value of every list); the fleet has V × len(seeds) members, variant-major (member
    ``i * len(seeds) + j`` is variant i with seed ``seeds[j]``). Hyperparameters are the SB3 class's keyword
    arguments, the thesis's settings (:mod:`sb3_dbrm.common.thesis`) where not given.

    Not supported (refused): learning-rate schedules, ``train_freq`` in episodes (members' episodes end at
    different steps), n-step returns, ``optimize_memory_usage``, custom replay buffers, optimizers other
    than Adam, non-flat observations, non-Discrete actions. Only DQN's target network uses ``tau``.

    DSBRM draws each transition's second sample at every step, for every member, from the state before the
    step and the commanded action, with its own noise (:meth:`~sb3_dbrm.fleet.envs.BatchedFleetEnv.sample_next`
    and :meth:`~sb3_dbrm.fleet.envs.BatchedFleetEnv.second_sample_noise`: the draws of DSBRM's env stack),
    so it needs a batched env (:data:`~sb3_dbrm.fleet.envs.BATCHED_ENV_IDS`) and trains online only.

    :param algo: ``"dqn"``, ``"double_dqn"``, ``"dbrm"``, ``"pnorm_dbrm"`` or ``"dsbrm"``
    :param env: a registered env id (CartPole-v1, Acrobot-v1, MountainCar-v0 and their ``sb3_dbrm/Noisy*``
        versions step as numpy batches; any other id steps K gymnasium envs in a loop)
    :param seeds: the seeds of each variant
    :param vary: per-variant values of ``noise_level``, ``p``, ``residual_weight``, ``learning_rate``
    :param noise_level: action noise of every member (unless varied)
    :param names: one name per member (TensorBoard folders, saved files); default ``member000``, ...
    :param device: ``"cpu"``, ``"cuda"`` or ``"auto"``
    :param max_episode_steps: the training episodes' time limit, replacing the env's registered one (``None``
        keeps it); evaluation episodes have their own cap (:class:`~sb3_dbrm.fleet.evaluation.FleetEvaluation`)
    :param backprop: compute the gradient by hand (:mod:`sb3_dbrm.fleet.backprop`) where the architecture
        allows (tanh or ReLU MLPs): the same gradient as autograd, which ``False`` uses, with less overhead
    :param hyperparams: the SB3 class's keyword arguments
    """

    def __init__(
        self,
        algo: str,
        env: str,
        seeds: Sequence[int],
        vary: dict[str, Sequence[Any]] | None = None,
        noise_level: float = 0.0,
        names: Sequence[str] | None = None,
        device: th.device | str = "auto",
        max_episode_steps: int | None = None,
        backprop: bool = True,
        **hyperparams: Any,
    ) -> None:
        self._made_at = time.perf_counter()
        # wall-clock seconds of the work before this process: what the checkpoint it resumed from had recorded
        self.seconds_before = 0.0
        self.backprop = bool(backprop)
        integer = isinstance(max_episode_steps, (int, np.integer)) and not isinstance(max_episode_steps, bool)
        if max_episode_steps is not None and (not integer or max_episode_steps < 1):
            raise ValueError(f"`max_episode_steps` must be a positive integer or None (got {max_episode_steps!r})")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        if algo not in ALGORITHMS:
            raise ValueError(f"`algo` must be one of {tuple(ALGORITHMS)} (got {algo!r})")
        if not isinstance(env, str):
            raise TypeError(f"`env` must be a registered env id (got {env!r})")
        seeds = list(seeds)
        if not seeds:
            raise ValueError("`seeds` is empty: a fleet needs at least one seed")
        for seed in seeds:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"`seeds` must be non-negative integers (got {seed!r})")
        unknown = sorted(set(hyperparams) - set(SUPPORTED_HYPERPARAMS))
        if unknown:
            raise ValueError(
                f"the fleet does not support the hyperparameter(s) {unknown}; supported: {', '.join(SUPPORTED_HYPERPARAMS)}"
            )
        vary = dict(vary or {})
        bad_keys = sorted(set(vary) - set(VARY_KEYS))
        if bad_keys:
            raise ValueError(f"`vary` keys must be among {VARY_KEYS} (got {bad_keys}); other hyperparameters are shared")
        lengths = {key: len(values) for key, values in vary.items()}
        if len(set(lengths.values())) > 1 or 0 in lengths.values():
            raise ValueError(f"`vary` lists must be non-empty and of one length (got lengths {lengths})")
        for key in ("p", "residual_weight", "learning_rate"):
            if key in vary or key in hyperparams:
                self._check_applies(algo, key)
        n_variants = next(iter(lengths.values()), 1)
        action_space = gym.make(env).action_space
        if not isinstance(action_space, spaces.Discrete):
            raise TypeError(f"the fleet needs a Discrete action space, got {action_space} for {env}")

        self.algo = algo
        self.algo_class = ALGORITHMS[algo]
        # DSBRM: a second next state per transition, and the loss mean δ'·δ''
        self.double_sample = issubclass(self.algo_class, DSBRM)
        self.env_id = env
        self.seeds_per_variant = [int(seed) for seed in seeds]
        self.vary = {key: list(values) for key, values in vary.items()}
        self.device = get_device(device)
        self.hyperparams = {**(THESIS_DQN_HYPERPARAMS if algo in Q_LEARNING else THESIS_HYPERPARAMS), **hyperparams}
        # SB3's DQN policy has no Q-head options; QHeadPolicy is that policy with them
        with_head = algo == "dqn" and set(self.hyperparams.get("policy_kwargs") or {}) & set(HEAD_KWARGS)
        self.policy: str | type = QHeadPolicy if with_head else "MlpPolicy"
        # one SB3 model per variant checks every value as the SB3 class does, and gives spaces and settings
        self.variant_kwargs: list[dict[str, Any]] = []
        self.variant_noise: list[float] = []
        self.templates: list[DQN] = []
        for i in range(n_variants):
            kwargs = dict(self.hyperparams)
            noise = noise_level
            for key, values in self.vary.items():
                if key == "noise_level":
                    noise = values[i]
                else:
                    kwargs[key] = values[i]
            self.variant_kwargs.append(kwargs)
            self.variant_noise.append(noise)
            self.templates.append(self.algo_class(self.policy, gym.make(env), seed=seeds[0], device="cpu", **kwargs))
        self.members = [(i, seed) for i in range(n_variants) for seed in self.seeds_per_variant]
        self.n_members = len(self.members)
        self.seeds = [seed for _, seed in self.members]
        self.noise_levels = [float(self.variant_noise[i]) for i, _ in self.members]
        if names is None:
            names = [f"member{k:03d}" for k in range(self.n_members)]
        self.names = list(names)
        if len(self.names) != self.n_members or len(set(self.names)) != self.n_members:
            raise ValueError(f"`names` must be {self.n_members} distinct names (got {len(self.names)})")
        self._read_settings()
        # checks the noise levels and the action space
        self.env = make_fleet_env(env, self.seeds, self.noise_levels, self.max_episode_steps)
        if self.double_sample and not isinstance(self.env, BatchedFleetEnv):
            self.env.close()
            raise ValueError(
                f"a {algo} fleet draws a second next state from each (s, a), which only the batched fleet envs offer "
                f"(sample_next): {env} steps as {type(self.env).__name__}; batched: CartPole-v1, Acrobot-v1, "
                "MountainCar-v0 and their sb3_dbrm/Noisy* versions"
            )
        self._build()

    @staticmethod
    def _check_applies(algo: str, key: str) -> None:
        if key == "p" and algo != "pnorm_dbrm":
            raise ValueError(f"`p` is a hyperparameter of pnorm_dbrm, not of {algo}")
        if key == "residual_weight" and algo in Q_LEARNING:
            raise ValueError(f"`residual_weight` is a hyperparameter of dbrm, pnorm_dbrm and dsbrm, not of {algo}")

    def _read_settings(self) -> None:
        """The shared settings, from the template models (so exactly the SB3 class's reading of them)."""
        template = self.templates[0]
        if not isinstance(template.observation_space, spaces.Box) or len(template.observation_space.shape) != 1:
            raise TypeError(f"the fleet needs flat Box observations, got {template.observation_space}")
        if not isinstance(template.action_space, spaces.Discrete):
            raise TypeError(f"the fleet needs a Discrete action space, got {template.action_space}")
        for model in self.templates:
            if callable(model.learning_rate):
                raise ValueError("the fleet takes a constant `learning_rate` (vary it per member), not a schedule")
        if template.train_freq.unit != TrainFrequencyUnit.STEP:
            raise ValueError("the fleet's `train_freq` counts steps: members' episodes end at different steps")
        if set(template.replay_buffer_kwargs) - {"handle_timeout_termination"}:
            raise ValueError("the fleet's `replay_buffer_kwargs` may only hold `handle_timeout_termination`")
        if type(template.policy.q_net.features_extractor) is not FlattenExtractor:
            raise ValueError("the fleet's networks are MLPs on flat observations: no features_extractor_class")
        optimizer = template.policy.optimizer
        if type(optimizer) is not th.optim.Adam:
            raise ValueError(f"the fleet runs Adam, not {type(optimizer).__name__}")
        defaults = optimizer.defaults
        if defaults["weight_decay"] or defaults["amsgrad"] or defaults["maximize"]:
            raise ValueError("the fleet's Adam has no weight decay, AMSGrad nor maximize")
        self.adam_betas, self.adam_eps = tuple(defaults["betas"]), float(defaults["eps"])
        self.observation_space, self.action_space = template.observation_space, template.action_space
        self.buffer_size, self.batch_size = int(template.buffer_size), int(template.batch_size)
        self.learning_starts, self.gamma = int(template.learning_starts), float(template.gamma)
        self.train_freq = int(template.train_freq.frequency)
        self.gradient_steps = int(template.gradient_steps) if template.gradient_steps >= 1 else self.train_freq
        self.max_grad_norm = float(template.max_grad_norm)
        self.handle_timeout_termination = bool(template.replay_buffer_kwargs.get("handle_timeout_termination", True))
        self.stats_window_size = int(template._stats_window_size)
        self.exploration_schedule = LinearSchedule(
            template.exploration_initial_eps, template.exploration_final_eps, template.exploration_fraction
        )
        q_learning = self.algo in Q_LEARNING
        self.target_update_interval = int(template.target_update_interval) if q_learning else None
        self.tau = float(template.tau) if q_learning else None
        self.loss = "huber" if q_learning else template.loss
        policy = template.policy
        linears = member_linears(policy.q_net)
        self.activation_fn = policy.activation_fn
        self.head: StackedHead | None = None
        if isinstance(policy.q_net, QHeadNetwork):
            q_net = policy.q_net
            self.head = StackedHead(len(q_net.net_arch), len(q_net.head_net_arch) + 1, q_net.dueling, q_net.head_activation_fn)
            self.layer_sizes: list[Any] = [(linear.in_features, linear.out_features) for linear in linears]
            self.obs_dim = linears[0].in_features
        else:
            self.layer_sizes = [linears[0].in_features] + [linear.out_features for linear in linears]
            self.obs_dim = self.layer_sizes[0]
        per_member = [self.templates[i] for i, _ in self.members]
        self.learning_rates = [float(model.learning_rate) for model in per_member]  # type: ignore[arg-type]
        betas = [getattr(model, "residual_weight", 1.0) for model in per_member]
        self.residual_weight: float | th.Tensor = betas[0] if len(set(betas)) == 1 else th.tensor(betas, device=self.device)
        ps = [getattr(model, "p", 2.0) for model in per_member]
        self.p: float | th.Tensor = ps[0] if len(set(ps)) == 1 else th.tensor(ps, device=self.device).unsqueeze(1)
        # per-transition forms of the varied keys, made once rather than at every update
        if isinstance(self.residual_weight, th.Tensor):
            self._beta_rows = self.residual_weight.repeat_interleave(self.batch_size).unsqueeze(1)
            self._beta_members = self.residual_weight.view(-1, 1, 1)
        if isinstance(self.p, th.Tensor):
            self._p_is_two = self.p.squeeze(1) == 2.0
        # the loss and its gradient with respect to δ in closed form, where there is one (not for the p-norms)
        p_norm = isinstance(self.p, th.Tensor) or (self.algo == "pnorm_dbrm" and self.p != 2.0)
        self._loss_and_grad = huber_loss_and_grad if self.loss == "huber" else None if p_norm else squared_loss_and_grad

    def _build(self) -> None:
        """Networks initialized as SB3 initializes each member's, its optimizer, buffers and streams."""
        k = self.n_members
        self.q_net = StackedQNetwork(k, self.layer_sizes, self.activation_fn, self.device, self.head)
        for member, (variant, seed) in enumerate(self.members):
            template = self.templates[variant]
            # what SB3's _setup_model does: set_random_seed(seed), then build the policy (q_net first)
            with th.random.fork_rng(devices=[]):
                th.manual_seed(seed)
                policy = template.policy_class(  # type: ignore[call-arg]
                    template.observation_space, template.action_space, template.lr_schedule, **template.policy_kwargs
                )
            self.q_net.load_member(member, policy.q_net)
        self.q_target: StackedQNetwork | None = None
        if self.algo in Q_LEARNING:
            self.q_target = StackedQNetwork(k, self.layer_sizes, self.activation_fn, self.device, self.head)
            self.q_target.requires_grad_(False)
            self.q_target.copy_from(self.q_net)
        self._parameters = self.q_net.stacked_parameters()
        # the gradient by hand where the architecture allows (the same numbers as autograd, with less overhead)
        self._backprop = StackedBackprop(self.q_net) if self.backprop and supports_backprop(self.q_net) else None
        self._grad_q: th.Tensor | None = None
        self._target_pass = None
        if self._backprop is not None and self.q_target is not None:
            self._target_pass = StackedBackprop(self.q_target, gradients=False)
        grad_storage = self.q_net.attach_grads()  # every .grad a view of one flat buffer, Adam's input
        self.optimizer = StackedAdam(
            self._parameters, self.learning_rates, self.adam_betas, self.adam_eps, self.q_net.storage, grad_storage
        )
        self.streams = MemberStreams(
            self.seeds, self.batch_size, int(self.action_space.n), int(self.action_space.start), self.device
        )
        self.buffer: FleetReplayBuffer | None = None
        # the noise of DSBRM's second samples: each member's own generator, apart from its first sample's
        self._second_noise: ActionNoise | None = None
        if self.double_sample:
            assert isinstance(self.env, BatchedFleetEnv)
            self._second_noise = self.env.second_sample_noise()
        self.logs = MemberLogs(k, self.stats_window_size)
        self.num_timesteps = 0
        self.n_updates = 0
        self._n_calls = 0
        self.exploration_rate = 0.0  # as SB3's DQN before its first _on_step
        self.mode: str | None = None
        self._total = 0
        self._evaluation: FleetEvaluation | None = None
        self.terminations: list[list[int]] = [[] for _ in range(k)]
        self._reset_train_stats()

    # ------------------------------------------------------------------ the update

    def _reset_train_stats(self) -> None:
        self._train_stats = th.zeros(3, self.n_members, device=self.device)
        self._train_stats_count = 0
        self._dqn_residual = th.zeros(self.n_members, device=self.device)
        self._dqn_residual_count = 0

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
            return th.where(self._p_is_two, squared_loss(delta), power_mean_loss(delta, self.p))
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
        double = isinstance(batch, FleetDoubleBatch)  # DSBRM: Q(s'', ·) in the same pass
        inputs = self._backprop.inputs((3 if double else 2 if both else 1) * b, batch.observations)
        inputs[:, :b].copy_(batch.observations)
        if both:
            inputs[:, b : 2 * b].copy_(batch.next_observations)
        if double:
            inputs[:, 2 * b :].copy_(batch.second_next_observations)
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
        delta = (current_q - batch.rewards - bootstrap * next_max).view(k, b)
        if double:
            second_max, second_argmax = q_all[:, 2 * b :].max(dim=2, keepdim=True)
            second_bootstrap = (1 - batch.second_dones) * self.gamma
            second_delta = (current_q - batch.second_rewards - second_bootstrap * second_max).view(k, b)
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

    def _actions(self, observations: np.ndarray) -> np.ndarray:
        """ε-greedy actions of every member (uniform before learning starts), as SB3's ``_sample_action``."""
        coins, random_actions = self.streams.exploration_draws()
        if self.num_timesteps < self.learning_starts:
            return random_actions
        obs = th.as_tensor(observations, device=self.device).unsqueeze(1)
        greedy = self.q_values(obs).argmax(dim=2).squeeze(1).cpu().numpy() + int(self.action_space.start)
        return np.where(coins < self.exploration_rate, random_actions, greedy)

    def _evaluate(self, evaluation: FleetEvaluation) -> None:
        timestep = self.num_timesteps
        results = evaluation.evaluate(self.q_values, timestep, self.seeds, self.noise_levels, self.device)
        eval_scalars = {
            "eval/mc_return": np.array([result.mean for result in results]),
            "eval/mc_return_ci_low": np.array([result.ci_low for result in results]),
            "eval/mc_return_ci_high": np.array([result.ci_high for result in results]),
            "eval/mc_ep_length": np.array([result.lengths.mean() for result in results]),
        }
        self._dump(timestep, eval_scalars)

    # ------------------------------------------------------------------ online training

    def learn(
        self: SelfFleet,
        total_timesteps: int,
        evaluation: FleetEvaluation | None = None,
        tensorboard_log: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        log_interval: int = 1_000,
        checkpoint_dir: str | os.PathLike | None = None,
        checkpoint_interval: int | None = None,
        progress_bar: bool = False,
        recorder: Callable[..., None] | None = None,
    ) -> SelfFleet:
        """
        Train every member for ``total_timesteps`` environment steps, as SB3's ``learn()`` trains each.

        Per step, in SB3's order: ε-greedy actions, one batched env step, the evaluation if due (before the
        transition is stored, as a callback's ``on_step``), the transitions stored (never one that crosses an
        episode boundary: ended members are reset after), the exploration rate and DQN's target network updated,
        then, every ``train_freq`` steps after ``learning_starts``, ``gradient_steps`` updates.

        :param total_timesteps: environment steps of each member
        :param evaluation: the thesis's evaluation protocol (:class:`FleetEvaluation`), or ``None``
        :param tensorboard_log: folder of the members' TensorBoard folders (one per member name), a list of one
            folder per member, or ``None``
        :param log_interval: steps between log dumps (each evaluation dumps too)
        :param checkpoint_dir: folder of the checkpoint: a fleet started with a checkpoint there resumes from it
        :param checkpoint_interval: steps between checkpoints (default: 10 a run)
        :param progress_bar: show a progress bar
        :param recorder: called at every step, after the members stored their transitions and before that step's
            checkpoint, with the step's index (from 0; a resumed run goes on from its checkpoint's) and the K
            transitions: ``recorder(step, observations, actions, rewards, next_observations, terminated, truncated)``,
            arrays of shape (K, ...), ``next_observations`` the true last ones at an episode's end.
            :mod:`sb3_dbrm.fleet.collect` records datasets with it; it must not change the arrays
        :return: the fleet
        """
        self._check_run_args(total_timesteps, log_interval, checkpoint_dir, checkpoint_interval)
        self.mode = "online"
        if self.buffer is None:
            obs_dim = self.obs_dim
            self.buffer = FleetReplayBuffer(
                self.n_members, self.buffer_size, obs_dim, self.device, self.handle_timeout_termination, self.double_sample
            )
        resumed = self._try_resume(checkpoint_dir, "online", total_timesteps, evaluation)
        if not resumed:
            self._start(total_timesteps, evaluation)
            self._observations = self.env.reset()
            self._episode_returns = np.zeros(self.n_members)
            self._episode_lengths = np.zeros(self.n_members, dtype=np.int64)
        self.logs.open(self._tb_folders(tensorboard_log), purge_step=self.num_timesteps + 1 if resumed else None)
        if not resumed and evaluation is not None:
            self._evaluate(evaluation)  # before any training
        interval = checkpoint_interval or max(1, total_timesteps // 10)
        bar = self._progress(progress_bar, total_timesteps)
        try:
            while self.num_timesteps < total_timesteps:
                self._online_step(total_timesteps, evaluation, recorder)
                self._after_step(log_interval, checkpoint_dir, interval, bar)
            self._finish(evaluation, checkpoint_dir, log_interval)
        finally:
            self._close_run(bar)
        return self

    def _online_step(
        self, total_timesteps: int, evaluation: FleetEvaluation | None, recorder: Callable[..., None] | None = None
    ) -> None:
        assert self.buffer is not None
        observations = self._observations
        actions = self._actions(observations)
        second: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if self._second_noise is not None:
            assert isinstance(self.env, BatchedFleetEnv)
            # DSBRM's s'' ~ P(s, a): from the state before the step and the commanded action, with its own noise
            # draw, before the env steps (as DoubleSampleWrapper draws it from a snapshot)
            second = self.env.sample_next(actions, self._second_noise)
        next_observations, rewards, terminated, truncated = self.env.step(actions)
        self.num_timesteps += 1
        self._episode_returns += rewards
        self._episode_lengths += 1
        if evaluation is not None and evaluation.due(self.num_timesteps):
            self._evaluate(evaluation)
        self.buffer.add(observations, next_observations, actions, rewards, terminated, truncated, second)
        if recorder is not None:
            recorder(self.num_timesteps - 1, observations, actions, rewards, next_observations, terminated, truncated)
        ended = terminated | truncated
        if ended.any():
            for member in np.flatnonzero(ended):
                self.logs.episode_returns[member].append(float(self._episode_returns[member]))
                self.logs.episode_lengths[member].append(int(self._episode_lengths[member]))
                if terminated[member]:
                    self.terminations[member].append(self.num_timesteps)
            self._episode_returns[ended] = 0.0
            self._episode_lengths[ended] = 0
            next_observations = self.env.reset(ended)
        self._observations = next_observations
        # SB3's _on_step: DQN's target network, then the exploration rate at the new progress
        self._n_calls += 1
        if self.q_target is not None and self._n_calls % max(self.target_update_interval or 1, 1) == 0:
            self._sync_target()
        self.exploration_rate = self.exploration_schedule(1.0 - self.num_timesteps / total_timesteps)
        if self.num_timesteps % self.train_freq == 0 and self.num_timesteps > self.learning_starts:
            for _ in range(self.gradient_steps):
                self.update(self.buffer.sample(self.streams.indices(self.buffer.size())))

    # ------------------------------------------------------------------ offline training

    def learn_offline(
        self: SelfFleet,
        datasets: TransitionDataset | str | os.PathLike | Sequence[TransitionDataset | str | os.PathLike],
        gradient_steps: int,
        evaluation: FleetEvaluation | None = None,
        tensorboard_log: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
        log_interval: int = 1_000,
        checkpoint_dir: str | os.PathLike | None = None,
        checkpoint_interval: int | None = None,
        progress_bar: bool = False,
    ) -> SelfFleet:
        """
        Train every member on a fixed dataset, never stepping an environment: ``train_offline``'s semantics.

        Each iteration is one gradient step of every member on a minibatch of its own dataset; a "timestep" is
        a gradient step (evaluations and logs count them); DQN's target network is updated every
        ``target_update_interval`` gradient steps; ``learning_starts`` and the exploration rate play no role.

        :param datasets: one dataset shared by every member, or one per member (datasets or ``.npz`` paths; one given to
            several members, the same object or path, is stored once)
        :param gradient_steps: gradient steps of each member
        :param evaluation: the thesis's evaluation protocol, or ``None``
        :param tensorboard_log: folder of the members' TensorBoard folders, or ``None``
        :param log_interval: gradient steps between log dumps
        :param checkpoint_dir: folder of the checkpoint (resumes from one found there)
        :param checkpoint_interval: gradient steps between checkpoints (default: 10 a run)
        :param progress_bar: show a progress bar
        :return: the fleet
        """
        self._check_run_args(gradient_steps, log_interval, checkpoint_dir, checkpoint_interval)
        if self.double_sample:
            raise ValueError(f"{self.algo} needs a second next state per transition, which datasets lack; train it online")
        self.mode = "offline"
        self._load_datasets(datasets)
        assert self.buffer is not None
        resumed = self._try_resume(checkpoint_dir, "offline", gradient_steps, evaluation)
        if not resumed:
            self._start(gradient_steps, evaluation)
        self.logs.open(self._tb_folders(tensorboard_log), purge_step=self.num_timesteps + 1 if resumed else None)
        if not resumed and evaluation is not None:
            self._evaluate(evaluation)
        interval = checkpoint_interval or max(1, gradient_steps // 10)
        rows = self._member_rows
        sizes = self.buffer.row_sizes[rows].unsqueeze(1)  # type: ignore[index]
        bar = self._progress(progress_bar, gradient_steps)
        try:
            while self.num_timesteps < gradient_steps:
                self.update(self.buffer.sample(self.streams.indices(sizes), rows))
                self.num_timesteps += 1
                if self.q_target is not None and self.num_timesteps % (self.target_update_interval or 1) == 0:
                    self._sync_target()
                if evaluation is not None and evaluation.due(self.num_timesteps):
                    self._evaluate(evaluation)
                self._after_step(log_interval, checkpoint_dir, interval, bar)
            self._finish(evaluation, checkpoint_dir, log_interval)
        finally:
            self._close_run(bar)
        return self

    def _load_datasets(self, datasets: Any) -> None:
        items = list(datasets) if isinstance(datasets, (list, tuple)) else [datasets]
        if len(items) not in (1, self.n_members):
            raise ValueError(f"`datasets` must hold one dataset or one per member ({self.n_members}), got {len(items)}")
        # a dataset given to several members (the same object, or the same path) is stored once, in one row
        keys = [id(item) if isinstance(item, TransitionDataset) else os.fspath(item) for item in items]
        row_of: dict[Any, int] = {}
        firsts = []  # the first member given each distinct dataset
        for key, item in zip(keys, items, strict=True):
            if key not in row_of:
                row_of[key] = len(firsts)
                firsts.append(item)
        loaded = [item if isinstance(item, TransitionDataset) else TransitionDataset.load(item) for item in firsts]
        for dataset in loaded:
            dataset.check_spaces(self.observation_space, self.action_space)
        longest = max(len(dataset) for dataset in loaded)
        buffer = FleetReplayBuffer(len(loaded), longest, self.obs_dim, self.device, self.handle_timeout_termination)
        for row, dataset in enumerate(loaded):
            done = dataset.terminated if self.handle_timeout_termination else dataset.terminated | dataset.truncated
            buffer.fill_row(
                row, dataset.observations, dataset.next_observations, dataset.actions.reshape(-1), dataset.rewards, done
            )
        buffer.row_sizes = th.tensor([len(dataset) for dataset in loaded], device=self.device)
        buffer.full = True
        self.buffer = buffer
        rows = [row_of[key] for key in keys] if len(keys) > 1 else [0] * self.n_members
        self._member_rows = th.tensor(rows, dtype=th.int64, device=self.device)

    # ------------------------------------------------------------------ run bookkeeping

    @staticmethod
    def _check_run_args(total: int, log_interval: int, checkpoint_dir: Any, checkpoint_interval: int | None) -> None:
        for name, value in (("total_timesteps", total), ("log_interval", log_interval)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"`{name}` must be an integer >= 1 (got {value!r})")
        if checkpoint_interval is not None and (
            not isinstance(checkpoint_interval, (int, np.integer)) or checkpoint_interval < 1
        ):
            raise ValueError(f"`checkpoint_interval` must be an integer >= 1 or None (got {checkpoint_interval!r})")

    def _start(self, total: int, evaluation: FleetEvaluation | None) -> None:
        self.num_timesteps = 0
        self.start_time = time.time()
        if evaluation is not None:
            evaluation.schedule(0, total, self.n_members)

    def _after_step(self, log_interval: int, checkpoint_dir: Any, checkpoint_interval: int, bar: Any) -> None:
        if self.num_timesteps % log_interval == 0:
            self._dump(self.num_timesteps)
        if checkpoint_dir is not None and self.num_timesteps % checkpoint_interval == 0:
            self.save_checkpoint(checkpoint_dir)
        if bar is not None:
            bar.update(1)

    def _close_run(self, bar: Any) -> None:
        if bar is not None:
            bar.close()
        self.logs.close()

    def _finish(self, evaluation: FleetEvaluation | None, checkpoint_dir: Any, log_interval: int) -> None:
        if evaluation is not None and evaluation.n_done < evaluation.n_evals:
            self._evaluate(evaluation)  # the last, after the final updates
        elif self.num_timesteps % log_interval != 0:
            self._dump(self.num_timesteps)
        if checkpoint_dir is not None:
            self.save_checkpoint(checkpoint_dir)

    def _tb_folders(self, tensorboard_log: Any) -> list[str | os.PathLike] | None:
        if tensorboard_log is None or isinstance(tensorboard_log, (list, tuple)):
            return tensorboard_log
        return [Path(tensorboard_log) / name for name in self.names]

    @staticmethod
    def _progress(enabled: bool, total: int) -> Any:
        if not enabled:
            return None
        from tqdm.auto import tqdm

        return tqdm(total=total, unit="step", smoothing=0.05)

    # ------------------------------------------------------------------ checkpoints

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
        }
        return hashlib.sha256(json.dumps(described, sort_keys=True, default=repr).encode()).hexdigest()[:16]

    def save_checkpoint(self, checkpoint_dir: str | os.PathLike) -> Path:
        """
        Write the whole state of the run (weights, Adam, buffers, generators, envs, schedules, logs, evaluations).

        Atomic: a kill leaves the previous checkpoint or the new one, never a partial file.

        :param checkpoint_dir: the folder
        :return: the checkpoint's path
        """
        assert self.buffer is not None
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
            "seconds": self.elapsed_seconds,
        }
        if self.mode == "online":
            state["env"] = self.env.get_state()
            state["episode"] = (self._observations, self._episode_returns, self._episode_lengths)
        folder = Path(checkpoint_dir)
        # atomic, the checkpoint it replaces kept beside it (fleet_checkpoint.pt.prev)
        path = save_state(state, folder / CHECKPOINT_FILE)
        # what a plan reads, without the buffers
        write_progress(folder, self.mode, self.num_timesteps, self._total, state["seconds"])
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
        self.seconds_before = float(state.get("seconds", 0.0))  # 0 in a checkpoint written before it was kept
        if evaluation is not None:
            evaluation.eval_timesteps = list(state["evaluation"]["eval_timesteps"])
            evaluation.evaluations = state["evaluation"]["evaluations"]
        self.start_time = time.time()
        return True

    # ------------------------------------------------------------------ members as SB3 models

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
