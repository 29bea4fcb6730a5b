"""
A fleet's settings and its construction: the arguments checked, the SB3 class's reading of the hyperparameters
(one template model per variant), the members' networks initialized as SB3 initializes them, Adam, streams, logs.
"""

import time
from collections.abc import Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.utils import LinearSchedule, get_device
from stable_baselines3.dqn.policies import QNetwork

from sb3_dbrm.common.heads import NETWORK_OPTIONS, QHeadNetwork, QHeadPolicy
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.dbrm import DBRM
from sb3_dbrm.double_dqn import DoubleDQN
from sb3_dbrm.dsbrm import DSBRM
from sb3_dbrm.fleet.backprop import StackedBackprop, huber_loss_and_grad, squared_loss_and_grad
from sb3_dbrm.fleet.backprop import supports as supports_backprop
from sb3_dbrm.fleet.best_checkpoint import MemberBestCheckpoints
from sb3_dbrm.fleet.buffers import FleetReplayBuffer, MemberStreams
from sb3_dbrm.fleet.envs import ActionNoise, BatchedFleetEnv, make_fleet_env
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.logs import MemberLogs
from sb3_dbrm.fleet.networks import StackedAdam, StackedHead, StackedQNetwork, member_linears
from sb3_dbrm.pnorm_dbrm import PNormDBRM
from sb3_dbrm.wrappers import RandomActionWrapper

ALGORITHMS: dict[str, type[DQN]] = {
    "dqn": DQN,
    "double_dqn": DoubleDQN,
    "dbrm": DBRM,
    "pnorm_dbrm": PNormDBRM,
    "dsbrm": DSBRM,
}
# the algorithms with a target network (Huber loss, target synced every target_update_interval steps)
Q_LEARNING = ("dqn", "double_dqn")
# policy_kwargs of the Q-head and the trunk's initialization (sb3_dbrm.common.heads): SB3's DQN takes them through
# QHeadPolicy
HEAD_KWARGS = NETWORK_OPTIONS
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


def _loss_of(model: DQN) -> str:
    """The loss of a DBRM, PNormDBRM or DSBRM model (typed as the DQN it derives from)."""
    assert isinstance(model, DBRM)
    return str(model.loss)


class FleetSettings:
    """The fleet's settings and state, as made at construction (:class:`~sb3_dbrm.fleet.fleet.Fleet` documents them)."""

    # set by the run loops (online: the members' current observations and episodes; offline: each member's dataset
    # row); declared here for the checkpoints, which save and restore them
    _observations: np.ndarray
    _episode_returns: np.ndarray
    _episode_lengths: np.ndarray
    _member_rows: th.Tensor
    start_time: float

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
        best_checkpoint_freq: int | None = None,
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
        integer = isinstance(best_checkpoint_freq, (int, np.integer)) and not isinstance(best_checkpoint_freq, bool)
        if best_checkpoint_freq is not None and (not integer or best_checkpoint_freq < 1):
            raise ValueError(f"`best_checkpoint_freq` must be a positive integer or None (got {best_checkpoint_freq!r})")
        self.best_checkpoint_freq = None if best_checkpoint_freq is None else int(best_checkpoint_freq)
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
        # SB3 converts the argument to a TrainFreq (_convert_train_freq), but annotates the attribute as the argument
        train_freq = cast(TrainFreq, template.train_freq)
        if train_freq.unit != TrainFrequencyUnit.STEP:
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
        self.adam_fused = bool(defaults.get("fused"))  # DBRM's policy asks for the fused kernel; SB3's DQN does not
        self.observation_space, self.action_space = template.observation_space, template.action_space
        self.buffer_size, self.batch_size = int(template.buffer_size), int(template.batch_size)
        self.learning_starts, self.gamma = int(template.learning_starts), float(template.gamma)
        self.train_freq = int(train_freq.frequency)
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
        self.loss = "huber" if q_learning else _loss_of(template)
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
            # the members of each distinct p, whose losses are computed with p a number, as their SB3 class computes
            # them (a power with a tensor exponent rounds differently from one with a number)
            self._p_groups = [
                (value, th.tensor([k for k, p in enumerate(ps) if p == value], device=self.device))
                for value in dict.fromkeys(ps)
            ]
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
            assert isinstance(policy.q_net, QNetwork)
            self.q_net.load_member(member, policy.q_net)
        self.q_target: StackedQNetwork | None = None
        if self.algo in Q_LEARNING:
            self.q_target = StackedQNetwork(k, self.layer_sizes, self.activation_fn, self.device, self.head)
            self.q_target.requires_grad_(False)
            self.q_target.copy_from(self.q_net)
        self._parameters = self.q_net.stacked_parameters()
        self.best_checkpoints: MemberBestCheckpoints | None = None
        if self.best_checkpoint_freq is not None:
            self.best_checkpoints = MemberBestCheckpoints(
                self.q_net, self.q_target, self.best_checkpoint_freq, self.learning_starts
            )
        # the gradient by hand where the architecture allows (the same numbers as autograd, with less overhead)
        self._backprop = StackedBackprop(self.q_net) if self.backprop and supports_backprop(self.q_net) else None
        self._grad_q: th.Tensor | None = None
        self._target_pass = None
        if self._backprop is not None and self.q_target is not None:
            self._target_pass = StackedBackprop(self.q_target, gradients=False)
        grad_storage = self.q_net.attach_grads()  # every .grad a view of one flat buffer, Adam's input
        self.optimizer = StackedAdam(
            self._parameters,
            self.learning_rates,
            self.adam_betas,
            self.adam_eps,
            self.q_net.storage,
            grad_storage,
            self.adam_fused,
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

    def _reset_train_stats(self) -> None:
        self._train_stats = th.zeros(3, self.n_members, device=self.device)
        self._train_stats_count = 0
        self._dqn_residual = th.zeros(self.n_members, device=self.device)
        self._dqn_residual_count = 0
