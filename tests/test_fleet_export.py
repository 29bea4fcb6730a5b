"""
A member exported with ``Fleet.member(k)`` is its SB3 class: it continues as the fleet does, from SB3's own replay
buffer and optimizer; the fleet's replay sampling is SB3's ``ReplayBuffer``'s; a member does not depend on the fleet.
"""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure

from sb3_dbrm.fleet import Fleet

# (algo, settings, member exported): the fused Adam (DBRM's policy), torch's default Adam (DQN), a p-norm, a
# learning rate per member (the fleet's Adam written out), a full (wrapped) replay buffer
EXPORT_CASES = {
    "dbrm": ("dbrm", {}, 1),
    "dqn": ("dqn", {}, 0),
    "pnorm_dbrm": ("pnorm_dbrm", {"p": 6.0}, 1),
    "dbrm_two_learning_rates": ("dbrm", {"vary": {"learning_rate": [5e-4, 1e-3]}}, 3),
    "dbrm_full_buffer": ("dbrm", {"buffer_size": 250}, 1),
}


def sb3_positions(fleet: Fleet, indices: np.ndarray) -> np.ndarray:
    """The positions in an exported member's SB3 buffer of the fleet's buffer positions (exported oldest first)."""
    assert fleet.buffer is not None
    return (indices - fleet.buffer.pos) % fleet.buffer.buffer_size if fleet.buffer.full else indices


@pytest.mark.parametrize("case", list(EXPORT_CASES))
def test_exported_member_continues_training_as_the_fleet_does(case: str) -> None:
    """
    Export after 200 fleet updates, then 40 more updates in the SB3 class (its own buffer, its own Adam) and in the
    fleet on the same sampled transitions: weights and Adam's moments and step agree after every one of them, bit for
    bit.
    """
    algo, settings, k = EXPORT_CASES[case]
    fleet = Fleet(algo, "CartPole-v1", seeds=[0, 1], device="cpu", learning_starts=100, **settings)
    fleet.learn(300)
    assert fleet.n_updates == 200
    model = fleet.member(k)
    model.set_logger(configure(None, []))
    optimizer = model.policy.optimizer
    start = [param.detach().clone() for param in model.q_net.parameters()]
    for update in range(40):
        assert fleet.buffer is not None
        indices = fleet.streams.indices(fleet.buffer.size())
        fleet.update(fleet.buffer.sample(indices))
        # the same transitions, read from the SB3 replay buffer the member was exported with
        samples = model.replay_buffer._get_samples(sb3_positions(fleet, indices[k].numpy()))
        model.replay_buffer.sample = lambda *args, samples=samples, **kwargs: samples
        model.train(gradient_steps=1, batch_size=fleet.batch_size)
        for i, param in enumerate(model.q_net.parameters()):
            # the fleet's own tensors, read here: weights stored (K, in, out), SB3's (out, in); biases (K, 1, out)
            member = (lambda t: t[k].T) if i % 2 == 0 else (lambda t: t[k, 0])
            exp_avg, exp_avg_sq = fleet.optimizer.moments(i)
            state = optimizer.state[param]
            # bit for bit: the weights, and the moments (a moment paired with another weight's would differ by the order
            # of its largest entry)
            th.testing.assert_close(param, member(fleet.q_net.stacked_parameters()[i]), rtol=0, atol=0)
            for key, moment in (("exp_avg", exp_avg), ("exp_avg_sq", exp_avg_sq)):
                reference = member(moment)
                assert float(reference.abs().max()) > 0
                th.testing.assert_close(state[key], reference, rtol=0, atol=0)
            assert float(state["step"]) == fleet.optimizer.step_count == 201 + update
    params = list(model.q_net.parameters())
    moved = max(float((param.detach() - first).abs().max()) for param, first in zip(params, start, strict=True))
    # 40 Adam steps of up to the learning rate each: the weights moved a thousand times the tolerance
    assert moved > 1e-3, moved


@pytest.mark.parametrize("handle_timeout_termination", [True, False])
def test_replay_sampling_equals_sb3s_replay_buffer(handle_timeout_termination: bool) -> None:
    """The same stored transitions, in the fleet's buffer and in SB3's ``ReplayBuffer``, give the same samples."""
    buffer_size, n_steps = 150, 400  # wraps twice
    fleet = Fleet(
        "dbrm",
        "CartPole-v1",
        seeds=[0, 1, 2],
        device="cpu",
        buffer_size=buffer_size,
        learning_starts=10_000,  # only acting: the buffer is what is compared
        max_episode_steps=30,  # truncations as well as terminations
        replay_buffer_kwargs={"handle_timeout_termination": handle_timeout_termination},
    )
    template = fleet.templates[0]
    buffers = [
        ReplayBuffer(
            buffer_size,
            template.observation_space,
            template.action_space,
            device="cpu",
            handle_timeout_termination=handle_timeout_termination,
        )
        for _ in range(fleet.n_members)
    ]
    ends = {"terminated": 0, "truncated": 0}

    def record(step, observations, actions, rewards, next_observations, terminated, truncated) -> None:
        for k, buffer in enumerate(buffers):
            info = {"TimeLimit.truncated": bool(truncated[k] and not terminated[k])}
            done = np.array([terminated[k] or truncated[k]])
            row = slice(k, k + 1)
            buffer.add(observations[row], next_observations[row], actions[row], rewards[row], done, [info])
        ends["terminated"] += int(terminated.sum())
        ends["truncated"] += int((truncated & ~terminated).sum())

    fleet.learn(n_steps, recorder=record)
    assert ends["terminated"] > 0 and ends["truncated"] > 0
    assert fleet.buffer is not None and fleet.buffer.full and all(buffer.full for buffer in buffers)
    assert fleet.buffer.pos == buffers[0].pos == n_steps % buffer_size
    for _ in range(20):
        indices = fleet.streams.indices(fleet.buffer.size())
        batch = fleet.buffer.sample(indices)
        for k, buffer in enumerate(buffers):
            expected = buffer._get_samples(indices[k].numpy())
            th.testing.assert_close(batch.observations[k], expected.observations, rtol=0, atol=0)
            th.testing.assert_close(batch.actions[k], expected.actions, rtol=0, atol=0)
            th.testing.assert_close(batch.next_observations[k], expected.next_observations, rtol=0, atol=0)
            th.testing.assert_close(batch.dones[k], expected.dones, rtol=0, atol=0)
            th.testing.assert_close(batch.rewards[k], expected.rewards, rtol=0, atol=0)


@pytest.mark.parametrize(
    "algo, settings",
    [("dbrm", {}), ("dqn", {"tau": 0.5, "target_update_interval": 10}), ("dbrm", {"vary": {"learning_rate": [5e-4, 1e-3]}})],
)
def test_a_members_run_does_not_depend_on_the_fleets_size(algo: str, settings: dict) -> None:
    """Members 0 to 9 of a fleet of 10 seeds and of a fleet of 16 are bit-identical: weights and Adam's moments."""
    fleets = {
        n: Fleet(algo, "Acrobot-v1", seeds=range(n), device="cpu", learning_starts=100, **settings).learn(500)
        for n in (10, 16)
    }
    n_variants = len(settings.get("vary", {}).get("learning_rate", [None]))
    # members variant-major: variant i's seeds 0 to 9
    members = {n: [i * n + j for i in range(n_variants) for j in range(10)] for n in fleets}
    for i, (small, large) in enumerate(zip(fleets[10].optimizer.params, fleets[16].optimizer.params, strict=True)):
        th.testing.assert_close(small[members[10]], large[members[16]], rtol=0, atol=0)
        for mine, theirs in zip(fleets[10].optimizer.moments(i), fleets[16].optimizer.moments(i), strict=True):
            th.testing.assert_close(mine[members[10]], theirs[members[16]], rtol=0, atol=0)
