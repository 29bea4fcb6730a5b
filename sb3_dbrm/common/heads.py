"""
The Q-network of OpenAI Baselines' ``deepq`` as options of SB3's DQN policy: a dueling split, hidden layers between
the trunk and the Q-values, their activation, their initialization, and the trunk's initialization.

Baselines' ``build_q_func(network, hiddens=[256], dueling=True, layer_norm=False)`` puts, on the latent z of the
trunk (``mlp``: 64-64 tanh), an action-score stream (per width in ``hiddens`` a fully connected layer and a ReLU,
then a linear layer to one score per action) and, with ``dueling``, a state-value stream of the same shape ending in
one unit: Q(s, ·) = V(z) + A(z, ·) - mean_a A(z, a) (Wang et al. 2016, Eq. 9). Its layers take TF's default
initialization (glorot-uniform weights, zero biases). The trunk ``mlp`` builds each of its layers with
``fc(..., init_scale=np.sqrt(2))``: orthogonal weights of gain sqrt(2), zero biases (``baselines/a2c/utils.py``'s
``ortho_init``). Each of these pieces is a switch here, so that an ablation can take the network apart; with every
switch at its default the Q-network is SB3's own ``QNetwork``.
"""

import math
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_dbrm.common import checks

HEAD_INITS = ("torch", "glorot")
TRUNK_INITS = ("torch", "orthogonal")
# the gain of the trunk's orthogonal weights: Baselines' mlp builds its layers with fc(..., init_scale=np.sqrt(2))
ORTHOGONAL_GAIN = math.sqrt(2)

# deepq's defaults (build_q_func(hiddens=[256], dueling=True), TF's default initializers), as policy_kwargs
BASELINES_Q_HEAD: dict[str, Any] = dict(dueling=True, head_net_arch=[256], head_activation_fn=nn.ReLU, head_init="glorot")
# the trunk of Baselines' mlp (its layers' initialization; widths and activation are net_arch and activation_fn)
BASELINES_TRUNK: dict[str, Any] = dict(trunk_init="orthogonal")
# the options of the network beside SB3's QNetwork's, in the order the constructors take them
NETWORK_OPTIONS = ("dueling", "head_net_arch", "head_activation_fn", "head_init", "trunk_init")


def _head_options(owner: Any) -> dict[str, Any]:
    """The Q-network options an object holds, as the keyword arguments that rebuild it."""
    return {key: getattr(owner, key) for key in NETWORK_OPTIONS}


def glorot_init_(module: nn.Module) -> None:
    """
    Re-initialize every ``nn.Linear`` in ``module`` as TF's ``fully_connected`` does by default: weights glorot-uniform
    (U(-a, a), a = sqrt(6 / (fan_in + fan_out))), biases zero; the layers in the order ``module.modules()`` gives.

    :param module: the layers
    """
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)


def orthogonal_init_(module: nn.Module, gain: float = ORTHOGONAL_GAIN) -> None:
    """
    Re-initialize every ``nn.Linear`` in ``module`` as Baselines' ``fc(..., init_scale=gain)``: weights orthogonal
    (``torch.nn.init.orthogonal_``: orthonormal rows or columns, whichever are fewer) times ``gain``, biases zero;
    the layers in the order ``module.modules()`` gives.

    :param module: the layers
    :param gain: the weights' scale (Baselines' ``mlp``: sqrt(2))
    """
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight, gain=gain)
            nn.init.zeros_(layer.bias)


def _stream(in_dim: int, out_dim: int, net_arch: list[int], activation_fn: type[nn.Module], init: str) -> nn.Sequential:
    # Linear, activation per hidden width, then Linear to out_dim; initialized as soon as built, so that one
    # stream's switch leaves the random draws of the layers built before it alone
    stream = nn.Sequential(*create_mlp(in_dim, out_dim, net_arch, activation_fn))
    if init == "glorot":
        glorot_init_(stream)
    return stream


class QHeadNetwork(QNetwork):
    """
    Q-network for DQN with a head between the trunk and the Q-values: SB3's ``QNetwork`` when ``dueling=False``,
    ``head_net_arch=[]``, ``head_init="torch"`` and ``trunk_init="torch"`` (same layers, same initial weights under
    the same seed), and Baselines' ``deepq`` network with :data:`BASELINES_Q_HEAD` and :data:`BASELINES_TRUNK`.

    The layers, in the order they are built (and draw their initial weights):

    1. ``features_extractor`` (no parameters for vector observations: ``FlattenExtractor``);
    2. ``trunk``: per width in ``net_arch``, ``Linear`` then ``activation_fn``: the latent z;
    3. ``action_scores``: per width in ``head_net_arch``, ``Linear`` then ``head_activation_fn``; then
       ``Linear(·, n_actions)``: A(z, ·);
    4. with ``dueling``, ``state_value``: the same hidden widths, ``Linear`` then ``head_activation_fn`` each; then
       ``Linear(·, 1)``: V(z).

    Q(s, ·) = V(z) + A(z, ·) - mean_a A(z, a) with ``dueling``, else A(z, ·). The trunk keeps PyTorch's default
    initialization (``nn.Linear``'s: weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in))) unless
    ``trunk_init="orthogonal"``, which re-initializes its ``Linear`` layers right after the trunk is built, in layer
    order, as Baselines' ``mlp``: orthogonal weights of gain sqrt(2), zero biases (:func:`orthogonal_init_`); with
    ``head_init="glorot"`` each stream's ``Linear`` layers are re-initialized right after the stream is built,
    in layer order: weights glorot-uniform, biases zero (:func:`glorot_init_`).

    :param observation_space: Observation space
    :param action_space: Action space
    :param features_extractor: the features extractor
    :param features_dim: its output size
    :param net_arch: the trunk's hidden widths
    :param activation_fn: the trunk's activation
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param dueling: add the state-value stream and center the action scores
    :param head_net_arch: the hidden widths of each stream (``[]``: one linear layer per stream)
    :param head_activation_fn: the activation after each hidden layer of the streams
    :param head_init: ``"torch"`` (PyTorch's default) or ``"glorot"`` (TF's default) for the streams' layers
    :param trunk_init: ``"torch"`` (PyTorch's default) or ``"orthogonal"`` (Baselines' ``mlp``) for the trunk's layers
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        dueling: bool = False,
        head_net_arch: list[int] | None = None,
        head_activation_fn: type[nn.Module] = nn.ReLU,
        head_init: str = "torch",
        trunk_init: str = "torch",
    ) -> None:
        # QNetwork.__init__ would build (and draw the weights of) the single MLP this network replaces
        BasePolicy.__init__(
            self,
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        self.net_arch = [64, 64] if net_arch is None else net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.dueling = dueling
        self.head_net_arch = [] if head_net_arch is None else head_net_arch
        self.head_activation_fn = head_activation_fn
        self.head_init = head_init
        self.trunk_init = trunk_init
        self.trunk = nn.Sequential(*create_mlp(features_dim, -1, self.net_arch, activation_fn))
        if trunk_init == "orthogonal":  # as soon as built, as the streams are
            orthogonal_init_(self.trunk)
        latent_dim = self.net_arch[-1] if self.net_arch else features_dim
        n_actions = int(self.action_space.n)
        self.action_scores = _stream(latent_dim, n_actions, self.head_net_arch, head_activation_fn, head_init)
        self.state_value = _stream(latent_dim, 1, self.head_net_arch, head_activation_fn, head_init) if dueling else None

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """
        Predict the q-values.

        :param obs: Observation
        :return: The estimated Q-Value for each action.
        """
        latent = self.trunk(self.extract_features(obs, self.features_extractor))
        scores = self.action_scores(latent)
        if self.state_value is None:
            return scores
        # Q = V + (A - mean_a A): the mean, not the max, as deepq (and Wang et al.'s experiments) use
        return self.state_value(latent) + scores - scores.mean(dim=1, keepdim=True)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **_head_options(self)}


class QHeadPolicy(DQNPolicy):
    """
    SB3's DQN policy with the Q-head options of :class:`QHeadNetwork`, for ``DQN`` and its subclasses:
    ``DQN(QHeadPolicy, env, policy_kwargs=dict(dueling=True))``, or Baselines' ``deepq`` head with
    ``policy_kwargs=dict(net_arch=[64, 64], activation_fn=nn.Tanh, **BASELINES_Q_HEAD)``. The target network is
    built by the same function, so it has the same head.

    With every head option at its default the networks are SB3's ``QNetwork``: the same modules, parameter names and
    initial weights as ``DQNPolicy``'s, so saved models and code reading ``q_net.q_net`` are unaffected.

    Takes the arguments of :class:`stable_baselines3.dqn.policies.DQNPolicy`, plus:

    :param dueling: a state-value stream beside the action scores, Q = V + A - mean_a A (default ``False``)
    :param head_net_arch: hidden widths of each stream after the trunk (default ``[]``; deepq's is ``[256]``)
    :param head_activation_fn: activation after each of those hidden layers (default ``nn.ReLU``, as deepq's)
    :param head_init: initialization of the streams' layers: ``"torch"`` (PyTorch's default, SB3's) or ``"glorot"``
        (TF's default: glorot-uniform weights, zero biases, as deepq's)
    :param trunk_init: initialization of the trunk's layers: ``"torch"`` (PyTorch's default, SB3's) or
        ``"orthogonal"`` (Baselines' ``mlp``: orthogonal weights of gain sqrt(2), zero biases)
    """

    def __init__(
        self,
        *args: Any,
        dueling: bool = False,
        head_net_arch: list[int] | None = None,
        head_activation_fn: type[nn.Module] = nn.ReLU,
        head_init: str = "torch",
        trunk_init: str = "torch",
        **kwargs: Any,
    ) -> None:
        # Set before DQNPolicy.__init__, which builds the networks
        self.dueling = checks.boolean("dueling", dueling)
        if head_net_arch is not None and not isinstance(head_net_arch, (list, tuple)):
            raise ValueError(f"`head_net_arch` must be a list of layer widths, e.g. [256] (got {head_net_arch!r})")
        self.head_net_arch = [checks.integer("head_net_arch", width, 1) for width in (head_net_arch or [])]
        self.head_activation_fn = head_activation_fn
        self.head_init = checks.choice("head_init", head_init, HEAD_INITS)
        self.trunk_init = checks.choice("trunk_init", trunk_init, TRUNK_INITS)
        super().__init__(*args, **kwargs)

    @property
    def has_head(self) -> bool:
        """Whether the Q-network differs from SB3's ``QNetwork``."""
        return self.dueling or bool(self.head_net_arch) or self.head_init != "torch" or self.trunk_init != "torch"

    def make_q_net(self) -> QNetwork:
        if not self.has_head:
            return super().make_q_net()
        # A features extractor of its own for each network, as DQNPolicy's
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return QHeadNetwork(
            **net_args,
            dueling=self.dueling,
            head_net_arch=self.head_net_arch,
            head_activation_fn=self.head_activation_fn,
            head_init=self.head_init,
            trunk_init=self.trunk_init,
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), **_head_options(self)}
