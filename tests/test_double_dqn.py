"""DoubleDQN: SB3's DQN with the Double DQN target, everything else DQN's."""

import copy

import numpy as np
import pytest
import torch as th
from rl_zoo3 import ALGOS
from stable_baselines3 import DQN
from torch.nn import functional as F

from sb3_dbrm import DoubleDQN
from sb3_dbrm.common.heads import BASELINES_Q_HEAD
from sb3_dbrm.zoo import hyperparams_path
from sb3_dbrm.zoo.cli import main

SETTINGS = dict(learning_rate=1e-3, learning_starts=10**6, batch_size=32, gamma=0.99, max_grad_norm=10, seed=0, device="cpu")


def filled(model_class: type, **kwargs):
    """A model whose buffer holds 300 transitions and which has not trained yet, each batch drawn from one fixed batch."""
    model = model_class("MlpPolicy", "CartPole-v1", **SETTINGS, **kwargs).learn(300)
    batch = model.replay_buffer.sample(SETTINGS["batch_size"])
    model.replay_buffer.sample = lambda *args, **kwargs: batch
    return model, batch


def randomize_target(model) -> None:
    # Online and target networks apart, so that argmax_a' Q_online(s', ·) and argmax_a' Q_target(s', ·) differ
    generator = th.Generator().manual_seed(1)
    with th.no_grad():
        for param in model.q_net_target.parameters():
            param.copy_(0.3 * th.randn(param.shape, generator=generator))


def parameters(module: th.nn.Module) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(module.parameters()).detach()


@pytest.mark.parametrize("policy_kwargs", [None, BASELINES_Q_HEAD], ids=["plain", "dueling"])
def test_one_gradient_step_matches_the_double_dqn_equation(policy_kwargs):
    model, batch = filled(DoubleDQN, policy_kwargs=policy_kwargs)
    randomize_target(model)
    online, target = copy.deepcopy(model.q_net), copy.deepcopy(model.q_net_target)
    optimizer = th.optim.Adam(online.parameters(), lr=SETTINGS["learning_rate"])

    # y = r + γ (1 - done) Q_target(s', argmax_a' Q_online(s', a'))
    with th.no_grad():
        best = online(batch.next_observations).argmax(dim=1)
        q_next = target(batch.next_observations)[th.arange(len(best)), best].reshape(-1, 1)
        y = batch.rewards + (1 - batch.dones) * SETTINGS["gamma"] * q_next
        # The test means something only where Double DQN's target is not DQN's, max_a' Q_target(s', a')
        dqn_next = target(batch.next_observations).max(dim=1, keepdim=True).values
        assert not th.allclose(q_next, dqn_next)
    q = online(batch.observations)[th.arange(len(best)), batch.actions.long().reshape(-1)].reshape(-1, 1)
    loss = F.smooth_l1_loss(q, y)
    optimizer.zero_grad()
    loss.backward()
    th.nn.utils.clip_grad_norm_(online.parameters(), SETTINGS["max_grad_norm"])
    optimizer.step()

    model.train(gradient_steps=1, batch_size=SETTINGS["batch_size"])
    th.testing.assert_close(parameters(model.q_net), parameters(online), rtol=0, atol=1e-6)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(loss.item(), abs=1e-6)
    # The target network is not trained
    assert th.equal(parameters(model.q_net_target), parameters(target))


def test_with_online_equal_to_target_it_is_dqn():
    (double, _), (dqn, _) = filled(DoubleDQN), filled(DQN)
    assert th.equal(parameters(double.policy), parameters(dqn.policy))
    assert th.equal(parameters(double.q_net), parameters(double.q_net_target))
    for model in (double, dqn):
        model.train(gradient_steps=1, batch_size=SETTINGS["batch_size"])
    assert th.equal(parameters(double.policy), parameters(dqn.policy))
    # And with the target network copied before every update, whole runs are DQN's, transition for transition
    # (each built and trained before the next is built: the seed sets NumPy's global generator, which both draw from)
    runs = [
        model_class(
            "MlpPolicy", "CartPole-v1", learning_starts=100, train_freq=1, target_update_interval=1, seed=2, device="cpu"
        ).learn(300)
        for model_class in (DoubleDQN, DQN)
    ]
    assert th.equal(parameters(runs[0].policy), parameters(runs[1].policy))
    assert np.array_equal(runs[0].replay_buffer.actions, runs[1].replay_buffer.actions)


def test_double_dqn_is_an_rl_zoo3_algorithm(tmp_path):
    assert ALGOS["double_dqn"] is DoubleDQN
    # The thesis's Q-learning settings, this project's dqn.yml, with Double DQN and Baselines' head
    head = "dict(net_arch=[64, 64], activation_fn=nn.Tanh, dueling=True, head_net_arch=[256], head_init='glorot')"
    argv = ["train", "--algo", "double_dqn", "--env", "CartPole-v1", "-conf", str(hyperparams_path("dqn"))]
    argv += ["-n", "200", "--num-threads", "1", "--seed", "0", "--eval-freq", "-1", "-f", str(tmp_path / "logs")]
    argv += ["-params", "learning_starts:100", f'policy_kwargs:"{head}"']
    assert main(argv) == 0
    trained = DoubleDQN.load(tmp_path / "logs" / "double_dqn" / "CartPole-v1_1" / "CartPole-v1.zip", device="cpu")
    assert trained.policy.dueling and trained.policy.head_net_arch == [256] and trained.target_update_interval == 500
