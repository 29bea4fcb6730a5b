"""The Q-head options (sb3_dbrm.common.heads): Baselines deepq's dueling head, each piece a switch, for the DQN family."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_dbrm import DBRM, DoubleDQN, PNormDBRM
from sb3_dbrm.common.heads import BASELINES_Q_HEAD, QHeadNetwork, QHeadPolicy

OBS_SPACE = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
ACTION_SPACE = spaces.Discrete(3)
TRUNK = dict(net_arch=[64, 64], activation_fn=nn.Tanh)
OBS = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, size=(16, 4)), dtype=th.float32)


def network(seed: int = 0, network_class: type = QHeadNetwork, **kwargs) -> nn.Module:
    th.manual_seed(seed)
    extractor = FlattenExtractor(OBS_SPACE)
    return network_class(OBS_SPACE, ACTION_SPACE, extractor, extractor.features_dim, **TRUNK, **kwargs)


def linear(x: th.Tensor, state: dict[str, th.Tensor], name: str) -> th.Tensor:
    return x @ state[f"{name}.weight"].T + state[f"{name}.bias"]


def test_dueling_q_is_v_plus_a_minus_mean_a_from_the_weights():
    q_net = network(**BASELINES_Q_HEAD)
    state = q_net.state_dict()
    z = th.tanh(linear(th.tanh(linear(OBS, state, "trunk.0")), state, "trunk.2"))
    advantage = linear(th.relu(linear(z, state, "action_scores.0")), state, "action_scores.2")
    value = linear(th.relu(linear(z, state, "state_value.0")), state, "state_value.2")
    expected = value + advantage - advantage.mean(dim=1, keepdim=True)
    assert advantage.shape == (16, 3) and value.shape == (16, 1)
    th.testing.assert_close(q_net(OBS), expected, rtol=0, atol=1e-6)
    # Baselines' layers: glorot-uniform weights, zero biases, in the head only
    assert all(not state[f"{stream}.{i}.bias"].any() for stream in ("action_scores", "state_value") for i in (0, 2))
    assert state["trunk.0.bias"].any()


def test_without_head_options_it_is_sb3_qnetwork():
    plain, ours = network(network_class=QNetwork), network(dueling=False, head_net_arch=[])
    assert [p.shape for p in plain.parameters()] == [p.shape for p in ours.parameters()]
    for mine, theirs in zip(ours.parameters(), plain.parameters(), strict=True):
        assert th.equal(mine, theirs)
    assert th.equal(ours(OBS), plain(OBS))
    # And the policies with the options at their defaults build QNetwork itself (the fleet reads q_net.q_net)
    dqn = DQN("MlpPolicy", "CartPole-v1", seed=3, device="cpu")
    with_head = DQN(QHeadPolicy, "CartPole-v1", seed=3, device="cpu")
    assert type(with_head.q_net) is QNetwork and type(with_head.q_net_target) is QNetwork
    assert dqn.policy.state_dict().keys() == with_head.policy.state_dict().keys()
    assert all(th.equal(a, b) for a, b in zip(dqn.policy.parameters(), with_head.policy.parameters(), strict=True))
    thesis_network = dict(net_arch=[64, 64], activation_fn=nn.Tanh)
    assert type(DBRM("MlpPolicy", "CartPole-v1", device="cpu", policy_kwargs=thesis_network).q_net) is QNetwork


BASE = dict(dueling=False, head_net_arch=[256], head_activation_fn=nn.ReLU, head_init="glorot")


def test_dueling_switch_adds_the_value_stream_and_nothing_else():
    without, with_ = network(**BASE), network(**dict(BASE, dueling=True))
    old, new = without.state_dict(), with_.state_dict()
    # The trunk and the action scores keep their weights; the new parameters are the state-value stream's
    assert all(th.equal(new[key], value) for key, value in old.items())
    assert {key.split(".")[0] for key in new.keys() - old.keys()} == {"state_value"}
    scores = without(OBS)
    value = with_.state_value(with_.trunk(OBS))
    th.testing.assert_close(with_(OBS), value + scores - scores.mean(dim=1, keepdim=True), rtol=0, atol=1e-6)


def test_head_net_arch_switch_changes_the_head_layers_only():
    deep, shallow = network(**BASE), network(**dict(BASE, head_net_arch=[]))
    assert all(th.equal(a, b) for a, b in zip(deep.trunk.parameters(), shallow.trunk.parameters(), strict=True))
    assert [p.shape for p in deep.action_scores.parameters()] == [(256, 64), (256,), (3, 256), (3,)]
    assert [p.shape for p in shallow.action_scores.parameters()] == [(3, 64), (3,)]


def test_head_activation_switch_changes_the_head_activation_only():
    relu, tanh = network(**dict(BASE, dueling=True)), network(**dict(BASE, dueling=True, head_activation_fn=nn.Tanh))
    assert all(th.equal(a, b) for a, b in zip(relu.parameters(), tanh.parameters(), strict=True))
    for stream in ("action_scores", "state_value"):
        assert [type(m) for m in getattr(relu, stream)] == [nn.Linear, nn.ReLU, nn.Linear]
        assert [type(m) for m in getattr(tanh, stream)] == [nn.Linear, nn.Tanh, nn.Linear]
    assert [type(m) for m in relu.trunk] == [type(m) for m in tanh.trunk] == [nn.Linear, nn.Tanh] * 2
    assert not th.equal(relu(OBS), tanh(OBS))


def test_head_init_switch_changes_the_head_initialization_only():
    glorot, torch_init = network(**dict(BASE, dueling=True)), network(**dict(BASE, dueling=True, head_init="torch"))
    assert all(th.equal(a, b) for a, b in zip(glorot.trunk.parameters(), torch_init.trunk.parameters(), strict=True))
    for stream in ("action_scores", "state_value"):
        for ours, default in zip(getattr(glorot, stream), getattr(torch_init, stream), strict=True):
            if not isinstance(ours, nn.Linear):
                continue
            fan_out, fan_in = ours.weight.shape
            assert ours.weight.abs().max() <= np.sqrt(6 / (fan_in + fan_out)) and not ours.bias.any()
            # nn.Linear's default: weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in))
            assert default.weight.abs().max() <= 1 / np.sqrt(fan_in) and default.bias.any()
            assert ours.weight.shape == default.weight.shape


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(head_init="xavier"), "`head_init` must be one of 'torch', 'glorot'"),
        (dict(head_net_arch=256), "`head_net_arch` must be a list"),
        (dict(head_net_arch=[0]), "`head_net_arch` must be an integer >= 1"),
        (dict(dueling="yes"), "`dueling` must be True or False"),
    ],
)
def test_bad_head_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DQN(QHeadPolicy, "CartPole-v1", policy_kwargs=kwargs, device="cpu")


def model(model_class: type):
    policy = QHeadPolicy if model_class is DQN else "MlpPolicy"
    # DQN's target network copied every 100 steps (DBRM has none)
    extra = {} if issubclass(model_class, DBRM) else dict(target_update_interval=100)
    kwargs = dict(learning_starts=100, train_freq=1, policy_kwargs=dict(TRUNK, **BASELINES_Q_HEAD), seed=0, device="cpu")
    return model_class(policy, "CartPole-v1", **kwargs, **extra)


ALGORITHMS = [DBRM, PNormDBRM, DQN, DoubleDQN]


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_trains_with_the_dueling_head(model_class):
    trained = model(model_class).learn(300)
    assert isinstance(trained.q_net, QHeadNetwork) and trained.q_net.state_value is not None
    assert trained._n_updates == 200
    assert all(th.isfinite(param).all() for param in trained.policy.parameters())
    if model_class in (DQN, DoubleDQN):
        # The target network has the same head (the updates copy the online one into it every 100 steps)
        assert isinstance(trained.q_net_target, QHeadNetwork)
        assert trained.q_net_target.state_dict().keys() == trained.q_net.state_dict().keys()


@pytest.mark.parametrize("model_class", ALGORITHMS)
def test_save_load_round_trip(model_class, tmp_path):
    trained = model(model_class).learn(200)
    trained.save(tmp_path / "model")
    loaded = model_class.load(tmp_path / "model", device="cpu")
    assert isinstance(loaded.q_net, QHeadNetwork)
    assert (loaded.policy.dueling, loaded.policy.head_net_arch, loaded.policy.head_init) == (True, [256], "glorot")
    for saved, restored in zip(trained.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(saved, restored)
    actions, _ = loaded.predict(OBS.numpy(), deterministic=True)
    assert np.array_equal(actions, trained.predict(OBS.numpy(), deterministic=True)[0])
    assert th.equal(loaded.q_net(OBS), trained.q_net(OBS))
    if model_class in (DQN, DoubleDQN):
        assert th.equal(loaded.q_net_target(OBS), trained.q_net_target(OBS))
    # The policy alone too (its constructor parameters carry the head options)
    trained.policy.save(tmp_path / "policy")
    policy = type(trained.policy).load(tmp_path / "policy", device="cpu")
    assert th.equal(policy.q_net(OBS), trained.q_net(OBS))
