"""Each fleet member is its SB3 algorithm: updates, Adam, schedules, evaluation, saving, resuming, bad input."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_dbrm import DBRM, DoubleDQN, PNormDBRM
from sb3_dbrm.common.evaluation import VectorizedEvaluator
from sb3_dbrm.common.heads import BASELINES_Q_HEAD
from sb3_dbrm.common.losses import huber_loss, squared_loss
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS
from sb3_dbrm.experiments.speed import random_dataset
from sb3_dbrm.fleet.backprop import huber_loss_and_grad, squared_loss_and_grad
from sb3_dbrm.fleet.buffers import FleetBatch
from sb3_dbrm.fleet.collect import collect_datasets
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.fleet import CHECKPOINT_FILE, Fleet, make_member_env
from sb3_dbrm.fleet.networks import StackedAdam, clip_member_grad_norms
from sb3_dbrm.fleet.progress import Progress, read_progress
from sb3_dbrm.offline import TransitionDataset

DEEPQ_HEAD = dict(net_arch=[64, 64], activation_fn=th.nn.Tanh, **BASELINES_Q_HEAD)
CASES = {
    "dqn": dict(algo="dqn"),
    "double_dqn": dict(algo="double_dqn"),
    "dqn_deepq_head": dict(algo="dqn", policy_kwargs=DEEPQ_HEAD),
    "dbrm_deepq_head": dict(algo="dbrm", policy_kwargs=DEEPQ_HEAD),
    "dbrm_head_no_dueling": dict(algo="dbrm", policy_kwargs=dict(head_net_arch=[32], head_init="glorot")),
    "dbrm": dict(algo="dbrm", vary={"residual_weight": [1.0, 0.5, 0.0]}),
    "dbrm_huber": dict(algo="dbrm", loss="huber", vary={"learning_rate": [5e-4, 1e-3, 1e-2]}),
    "pnorm_dbrm": dict(algo="pnorm_dbrm", vary={"p": [2.0, 6.0, 10.0]}),
}
CLASSES = {"dqn": DQN, "double_dqn": DoubleDQN, "dbrm": DBRM, "pnorm_dbrm": PNormDBRM}
PLAIN_CASES = [case for case in CASES if "policy_kwargs" not in CASES[case]]


def random_batch(fleet: Fleet, seed: int, reward_scales: list[float]) -> FleetBatch:
    """A batch per member; larger rewards give larger gradients (so some members clip and others do not)."""
    generator = th.Generator().manual_seed(seed)
    k, b, d = fleet.n_members, fleet.batch_size, fleet.obs_dim
    scales = th.tensor(reward_scales).repeat_interleave(k // len(reward_scales)).view(k, 1, 1)
    return FleetBatch(
        th.randn(k, b, d, generator=generator),
        th.randint(int(fleet.action_space.n), (k, b, 1), generator=generator),
        th.randn(k, b, d, generator=generator),
        (th.rand(k, b, 1, generator=generator) < 0.2).float(),
        th.randn(k, b, 1, generator=generator) * scales,
    )


def member_samples(batch: FleetBatch, k: int) -> ReplayBufferSamples:
    return ReplayBufferSamples(
        batch.observations[k], batch.actions[k], batch.next_observations[k], batch.dones[k], batch.rewards[k].reshape(-1, 1)
    )


def make_fleet(case: str, seeds: list[int], **kwargs) -> Fleet:
    config = dict(CASES[case])
    algo = config.pop("algo")
    return Fleet(algo, "CartPole-v1", seeds=seeds, device="cpu", **{**config, **kwargs})


def sb3_params(model: DQN) -> th.Tensor:
    return th.cat([param.detach().flatten() for param in model.q_net.parameters()])


def fleet_params(fleet: Fleet, k: int) -> th.Tensor:
    model = fleet.member(k)
    return sb3_params(model)


def stacked_member(tensors: list[th.Tensor], k: int) -> th.Tensor:
    """Member k's entries of stacked (K, in, out) weights and (K, 1, out) biases, flat in SB3's order and shapes."""
    return th.cat([(t[k].T if i % 2 == 0 else t[k, 0]).flatten() for i, t in enumerate(tensors)])


def assert_adam_state_equal(fleet: Fleet, k: int, model: DQN) -> None:
    """Member k's Adam moments, read from the fleet's tensors, against the SB3 model's optimizer , bit for bit."""
    states = [model.policy.optimizer.state[param] for param in model.q_net.parameters()]
    moments = [fleet.optimizer.moments(i) for i in range(len(fleet.optimizer.params))]
    for index, key in enumerate(("exp_avg", "exp_avg_sq")):
        mine = stacked_member([moment[index] for moment in moments], k)
        theirs = th.cat([state[key].flatten() for state in states])
        th.testing.assert_close(mine, theirs, rtol=0, atol=0)
    assert all(float(state["step"]) == fleet.optimizer.step_count for state in states)


@pytest.mark.parametrize("case", list(CASES))
def test_initialization_is_sb3s(case: str) -> None:
    fleet = make_fleet(case, seeds=[3])
    for k in range(fleet.n_members):
        variant, seed = fleet.members[k]
        model = CLASSES[fleet.algo](fleet.policy, make_member_env("CartPole-v1"), seed=seed, **fleet.variant_kwargs[variant])
        th.testing.assert_close(fleet_params(fleet, k), sb3_params(model), rtol=0, atol=0)


@pytest.mark.parametrize("case", PLAIN_CASES)
def test_updates_equal_sb3_train(case: str) -> None:
    """Each of 100 updates of member k equals its SB3 class's train() on the same weights and batch, Adam too, bit for bit."""
    # a norm between the members' gradient norms on these batches: some members clip, others not
    max_grad_norm = 0.4 if CASES[case]["algo"] in ("dqn", "double_dqn") or case == "dbrm_huber" else 1.0
    fleet = make_fleet(case, seeds=[0] if "vary" in CASES[case] else [0, 1, 2], max_grad_norm=max_grad_norm)
    models = [fleet.member(k) for k in range(fleet.n_members)]
    if fleet.q_target is not None:
        # a target network that differs from the online one
        with th.no_grad():
            for param in fleet.q_target.stacked_parameters():
                param.add_(0.05 * th.randn_like(param))
        models = [fleet.member(k) for k in range(fleet.n_members)]
    for model in models:
        model.set_logger(configure(None, []))
    clipped = set()
    for step in range(100):
        batch = random_batch(fleet, step, reward_scales=[0.01, 1.0, 30.0])
        # which members clip: their own norms against max_grad_norm
        losses, _, _ = fleet.member_losses(batch)
        params = fleet.q_net.stacked_parameters()
        grads = th.autograd.grad(losses.sum(), params)
        norms = clip_member_grad_norms([grad.clone() for grad in grads], fleet.max_grad_norm)
        clipped.update(int(k) for k in th.nonzero(norms > fleet.max_grad_norm).flatten())
        fleet.update(batch)
        for k, model in enumerate(models):
            model.replay_buffer.sample = lambda *args, k=k, batch=batch, **kwargs: member_samples(batch, k)
            model.train(gradient_steps=1, batch_size=fleet.batch_size)
        # every update: the weights (read from the fleet's own tensors) and Adam's state
        for k, model in enumerate(models):
            th.testing.assert_close(stacked_member(params, k), sb3_params(model), rtol=0, atol=0)
            assert_adam_state_equal(fleet, k, model)
    assert 0 < len(clipped) < fleet.n_members, "the test must clip some members and not others"


@pytest.mark.parametrize("case", [case for case in CASES if case not in PLAIN_CASES])
def test_head_updates_equal_sb3_train(case: str) -> None:
    """
    With the Q-head (sb3_dbrm.common.heads), each update's clipped gradient equals SB3's train() to 1e-6, and the
    weights follow SB3's over 20 updates. The weights are held to 1e-5, not 1e-6: the 256-unit ReLU layer's
    gradients include sums that cancel to ~1e-6, where the last bit of a sum taken in another order (bmm against
    mm) is a visible part of g / (|g| + eps) in Adam's step.
    """
    fleet = make_fleet(case, seeds=[0, 1, 2], max_grad_norm=1.0)
    models = [fleet.member(k) for k in range(fleet.n_members)]
    for model in models:
        model.set_logger(configure(None, []))
    for step in range(20):
        batch = random_batch(fleet, step, reward_scales=[0.01, 1.0, 30.0])
        fleet.update(batch)
        grads = th.cat([param.grad.transpose(1, 2).reshape(fleet.n_members, -1) for param in fleet._parameters], 1)
        for k, model in enumerate(models):
            model.replay_buffer.sample = lambda *args, k=k, batch=batch, **kwargs: member_samples(batch, k)
            model.train(gradient_steps=1, batch_size=fleet.batch_size)
            sb3_grads = th.cat([param.grad.flatten() for param in model.q_net.parameters()])
            assert sb3_grads.abs().max() > 0
            th.testing.assert_close(grads[k], sb3_grads, rtol=1e-4, atol=1e-6)
            th.testing.assert_close(fleet_params(fleet, k), sb3_params(model), rtol=0, atol=1e-5)


@pytest.mark.parametrize("case", PLAIN_CASES)
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_hand_written_gradient_equals_autograds(case: str, activation: str) -> None:
    """The fleet's gradient by hand (sb3_dbrm.fleet.backprop) equals autograd's on the same weights and batch."""
    activation_fn = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU}[activation]
    policy_kwargs = dict(net_arch=[64, 64], activation_fn=activation_fn)
    kwargs = dict(seeds=[0, 1] if "vary" in CASES[case] else [0, 1, 2], policy_kwargs=policy_kwargs)
    by_hand, by_autograd = make_fleet(case, **kwargs), make_fleet(case, backprop=False, **kwargs)
    assert by_hand._backprop is not None and by_autograd._backprop is None
    if by_hand.q_target is not None:
        # the same target network in both, one that differs from the online network
        for fleet in (by_hand, by_autograd):
            generator = th.Generator().manual_seed(1)
            with th.no_grad():
                for param in fleet.q_target.stacked_parameters():
                    param.add_(0.05 * th.randn(param.shape, generator=generator))
    for step in range(3):
        batch = random_batch(by_hand, step, reward_scales=[0.01, 1.0, 30.0])
        hand_losses, hand_delta, hand_q = by_hand._backprop_losses(batch)
        losses, delta, current_q = by_autograd.member_losses(batch)
        grads = th.autograd.grad(losses.sum(), by_autograd.q_net.stacked_parameters())
        th.testing.assert_close(hand_losses, losses.detach(), rtol=1e-6, atol=1e-7)
        th.testing.assert_close(hand_delta, delta.detach(), rtol=1e-6, atol=1e-7)
        th.testing.assert_close(hand_q, current_q.detach(), rtol=1e-6, atol=1e-7)
        for param, grad in zip(by_hand.q_net.stacked_parameters(), grads, strict=True):
            assert grad.abs().max() > 0
            th.testing.assert_close(param.grad, grad, rtol=1e-5, atol=1e-7)
        # and the whole update leaves both fleets with the same weights
        by_hand.update(batch)
        by_autograd.update(batch)
        for mine, theirs in zip(by_hand.q_net.stacked_parameters(), by_autograd.q_net.stacked_parameters(), strict=True):
            th.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("batch_size", [32, 7])
def test_closed_form_loss_gradients_are_autograds_bit_for_bit(batch_size: int) -> None:
    """The fleet's d loss / d δ for the squared and Huber losses, without autograd: the same bits."""
    delta = 3 * th.randn(4, batch_size, generator=th.Generator().manual_seed(0))
    delta[0, :2] = th.tensor([1.0, -1.0])  # Huber's kinks
    for loss, closed_form in ((squared_loss, squared_loss_and_grad), (huber_loss, huber_loss_and_grad)):
        leaf = delta.clone().requires_grad_()
        losses = loss(leaf)
        (grad,) = th.autograd.grad(losses.sum(), leaf)
        mine, my_grad = closed_form(delta)
        assert th.equal(mine, losses.detach()) and th.equal(my_grad, grad)
        assert (delta.abs() > 1).any() and (delta.abs() < 1).any()


def test_unsupported_activation_falls_back_to_autograd() -> None:
    fleet = make_fleet("dbrm", seeds=[0], policy_kwargs=dict(activation_fn=th.nn.ELU))
    assert fleet._backprop is None
    fleet.update(random_batch(fleet, 0, reward_scales=[1.0]))


def test_stacked_adam_is_k_independent_adams() -> None:
    """A member's trajectory does not depend on the other members of its fleet."""
    alone = make_fleet("dbrm", seeds=[5], vary={"residual_weight": [0.5]})
    together = make_fleet("dbrm", seeds=[5], vary={"residual_weight": [1.0, 0.5, 0.0]})
    for step in range(100):
        batch = random_batch(together, step, reward_scales=[1.0, 1.0, 1.0])
        together.update(batch)
        alone.update(FleetBatch(*(tensor[1:2] for tensor in batch)))
    th.testing.assert_close(together.q_net.flat()[1], alone.q_net.flat()[0], rtol=0, atol=0)


def test_stacked_adam_steps_as_torch_adam_bit_for_bit_across_a_state_reload() -> None:
    """After its first step the fused kernel is called directly: the same bits as torch's fused Adam, every step."""
    generator = th.Generator().manual_seed(0)
    shapes = [(3, 4, 64), (3, 1, 64), (3, 64, 2), (3, 1, 2)]
    mine = [th.randn(shape, generator=generator).requires_grad_() for shape in shapes]
    reference = [param.detach().clone().requires_grad_() for param in mine]
    adam = StackedAdam(mine, [5e-4] * 3)
    torch_adam = th.optim.Adam(reference, lr=5e-4, fused=True)
    for step in range(60):
        grads = [th.randn(shape, generator=generator) for shape in shapes]
        for param, other, grad in zip(mine, reference, grads, strict=True):
            param.grad, other.grad = grad.clone(), grad.clone()
        adam.step()
        torch_adam.step()
        assert all(th.equal(a, b) for a, b in zip(mine, reference, strict=True)), step
        if step == 30:  # a checkpoint's state loaded into a new optimizer goes on the same way
            state = adam.state_dict()
            adam = StackedAdam(mine, [5e-4] * 3)
            adam.load_state_dict(state)
    assert adam._fused_state is not None  # the direct path ran


def record_sb3_schedule(algo: str, total: int, **kwargs) -> dict[str, list]:
    thesis = THESIS_DQN_HYPERPARAMS if algo == "dqn" else THESIS_HYPERPARAMS
    model = CLASSES[algo]("MlpPolicy", make_member_env("CartPole-v1"), seed=0, **{**thesis, **kwargs})
    record: dict[str, list] = {"eps": [], "train": [], "sync": []}
    train = model.train

    def recording_train(gradient_steps: int, batch_size: int = 100) -> None:
        record["train"].append((model.num_timesteps, gradient_steps))
        train(gradient_steps, batch_size)

    model.train = recording_train
    if algo == "dqn":
        import stable_baselines3.dqn.dqn as dqn_module

        polyak = dqn_module.polyak_update

        def recording_polyak(*args, **kw):
            if record["sync"][-1:] != [model.num_timesteps]:
                record["sync"].append(model.num_timesteps)
            polyak(*args, **kw)

        dqn_module.polyak_update = recording_polyak
    from stable_baselines3.common.callbacks import BaseCallback

    class Eps(BaseCallback):
        def _on_step(self) -> bool:
            return True

    predict = model.predict

    def recording_predict(*args, **kw):
        record["eps"].append(model.exploration_rate)
        return predict(*args, **kw)

    model.predict = recording_predict
    try:
        model.learn(total, callback=Eps())
    finally:
        if algo == "dqn":
            dqn_module.polyak_update = polyak
    return record


@pytest.mark.parametrize("algo", ["dqn", "dbrm"])
def test_schedules_fire_when_sb3s_do(algo: str) -> None:
    settings = dict(learning_starts=50, train_freq=4, gradient_steps=2, exploration_fraction=0.5)
    if algo == "dqn":
        settings["target_update_interval"] = 30
    total = 300
    expected = record_sb3_schedule(algo, total, **settings)
    fleet = Fleet(algo, "CartPole-v1", seeds=[0, 1], device="cpu", **settings)
    record: dict[str, list] = {"eps": [], "train": [], "sync": []}
    actions, update, sync = fleet._actions, fleet.update, fleet._sync_target

    def recording_actions(observations):
        if fleet.num_timesteps >= fleet.learning_starts:  # SB3 calls predict only from then on
            record["eps"].append(fleet.exploration_rate)
        return actions(observations)

    def recording_update(batch):
        if record["train"] and record["train"][-1][0] == fleet.num_timesteps:
            record["train"][-1] = (fleet.num_timesteps, record["train"][-1][1] + 1)
        else:
            record["train"].append((fleet.num_timesteps, 1))
        update(batch)

    def recording_sync():
        record["sync"].append(fleet.num_timesteps)
        sync()

    fleet._actions, fleet.update, fleet._sync_target = recording_actions, recording_update, recording_sync
    fleet.learn(total)
    assert record["train"] == expected["train"]
    assert record["train"][0] == (52, 2)  # the first rollout past learning_starts
    np.testing.assert_allclose(record["eps"], expected["eps"], rtol=0, atol=1e-12)
    if algo == "dqn":
        # SB3 also syncs once at setup (num_timesteps 0), before any step
        assert record["sync"] == [step for step in expected["sync"] if step > 0]
        assert record["sync"][:3] == [30, 60, 90]


def test_evaluation_equals_the_sb3_evaluator() -> None:
    fleet = Fleet("dbrm", "sb3_dbrm/NoisyCartPole-v1", seeds=[4, 7], vary={"noise_level": [0.0, 0.3]}, device="cpu")
    fleet.learn(1_500)
    evaluation = FleetEvaluation("CartPole-v1", n_evals=2, n_episodes=12)
    evaluation.schedule(0, 10, fleet.n_members)
    results = evaluation.evaluate(fleet.q_values, 0, fleet.seeds, fleet.noise_levels, fleet.device)
    for k, result in enumerate(results):
        evaluator = VectorizedEvaluator(lambda k=k: make_member_env("CartPole-v1", fleet.noise_levels[k]), n_episodes=12)
        expected = evaluator.evaluate(fleet.member(k), seed=np.random.SeedSequence(fleet.seeds[k], spawn_key=(0,)))
        np.testing.assert_array_equal(result.returns, expected.returns)
        np.testing.assert_array_equal(result.lengths, expected.lengths)
        assert (result.ci_low, result.ci_high) == (expected.ci_low, expected.ci_high)


@pytest.mark.parametrize("algo, policy_kwargs", [("dqn", None), ("pnorm_dbrm", None), ("double_dqn", DEEPQ_HEAD)])
def test_saved_member_loads_and_predicts_identically(algo: str, policy_kwargs: dict | None, tmp_path: Path) -> None:
    fleet = Fleet(
        algo, "Acrobot-v1", seeds=[0, 1], device="cpu", **({"policy_kwargs": policy_kwargs} if policy_kwargs else {})
    )
    fleet.learn(1_200)
    files = fleet.save(tmp_path)
    observations = np.random.default_rng(0).normal(size=(64, 6)).astype(np.float32)
    for k, file in enumerate(files):
        loaded = CLASSES[algo].load(file, device="cpu")
        greedy = fleet.q_values(th.as_tensor(observations).unsqueeze(0).expand(fleet.n_members, -1, -1))[k].argmax(1)
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], greedy.numpy())
    assert (tmp_path / "fleet.json").exists()
    # a member continues training as an ordinary SB3 model: 100 updates move its weights, at most by Adam's bound
    model = fleet.member(1)
    assert model.replay_buffer.size() == 1_200
    before = sb3_params(model).clone()
    model.learn(100, reset_num_timesteps=False)
    assert model._n_updates == fleet.n_updates + 100
    moved = float((sb3_params(model) - before).abs().max())
    # an Adam step moves a weight by at most lr (1 - β1) / sqrt(1 - β2) (about 3.2 lr), once the bias corrections are ~1
    assert 1e-3 < moved <= 100 * 3.2 * fleet.learning_rates[1], moved


def test_max_episode_steps_replaces_the_training_time_limit() -> None:
    """H1 of the thesis study: training episodes capped at 1 000 steps instead of MountainCar's 200."""
    fleet = Fleet("dqn", "MountainCar-v0", seeds=[0, 1], device="cpu", max_episode_steps=1_000, learning_starts=3_000)
    fleet.learn(2_500)
    assert [list(lengths) for lengths in fleet.logs.episode_lengths] == [[1_000, 1_000]] * 2
    assert make_member_env("MountainCar-v0", 0.0, 1_000).spec.max_episode_steps == 1_000
    assert fleet.member(0).get_env().envs[0].spec.max_episode_steps == 1_000


def test_a_dataset_given_to_several_members_is_stored_once(tmp_path: Path) -> None:
    """The p-norm study's fleets give each seed's dataset to 3 members (p = 2, 6, 10): one row, the same training."""
    first, second = random_dataset("CartPole-v1", 400, seed=1), random_dataset("CartPole-v1", 300, seed=2)
    first.save(tmp_path / "first.npz")
    second.save(tmp_path / "second.npz")
    # members (p, seed): (2, 0), (2, 1), (6, 0), (6, 1); seed 0 trains on the first dataset, seed 1 on the second
    copies = [first, second, TransitionDataset.load(tmp_path / "first.npz"), TransitionDataset.load(tmp_path / "second.npz")]
    given = {
        "objects": [first, second, first, second],
        "paths": [tmp_path / "first.npz", tmp_path / "second.npz", str(tmp_path / "first.npz"), tmp_path / "second.npz"],
        "copies": copies,
    }
    weights = {}
    for name, datasets in given.items():
        fleet = Fleet("pnorm_dbrm", "CartPole-v1", seeds=[0, 1], vary={"p": [2.0, 6.0]}, device="cpu")
        fleet.learn_offline(datasets, 60, log_interval=60)
        assert fleet.buffer.data.shape[0] == (4 if name == "copies" else 2)
        assert fleet._member_rows.tolist() == ([0, 1, 2, 3] if name == "copies" else [0, 1, 0, 1])
        weights[name] = fleet.q_net.flat()
    assert th.equal(weights["objects"], weights["copies"]) and th.equal(weights["paths"], weights["copies"])


def test_learn_offline_logs_train_offlines_names_and_syncs_the_target(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 500
    from gymnasium import spaces

    env = make_member_env("CartPole-v1")
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    dataset = TransitionDataset(
        obs,
        rng.integers(2, size=n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 4)).astype(np.float32),
        rng.random(n) < 0.1,
        np.zeros(n, dtype=bool),
        env.observation_space,
        spaces.Discrete(2),
    )
    fleet = Fleet("dqn", "CartPole-v1", seeds=[0, 1], device="cpu", target_update_interval=100)
    syncs = []
    sync = fleet._sync_target
    fleet._sync_target = lambda: (syncs.append(fleet.num_timesteps), sync())
    evaluation = FleetEvaluation("CartPole-v1", n_evals=3, n_episodes=5)
    fleet.learn_offline(dataset, 400, evaluation=evaluation, log_interval=100)
    assert syncs == [100, 200, 300, 400]
    assert fleet.n_updates == 400
    assert [timestep for timestep, _ in evaluation.evaluations[0]] == [0, 200, 400]
    tags = set(fleet.logs.frame(0)["tag"])
    assert {"train/loss", "train/bellman_residual", "train/q_mean", "train/n_updates", "eval/mc_return"} <= tags


RESUME_SCRIPT = """
import sys, numpy as np, torch as th
th.set_num_threads(1)
from sb3_dbrm.fleet.fleet import Fleet
from sb3_dbrm.fleet.evaluation import FleetEvaluation
fleet = Fleet("dbrm", "sb3_dbrm/NoisyCartPole-v1", seeds=[0, 1], vary={"noise_level": [0.1]}, device="cpu")
evaluation = FleetEvaluation("sb3_dbrm/NoisyCartPole-v1", n_evals=3, n_episodes=5)
fleet.learn(4_000, evaluation=evaluation, checkpoint_dir=sys.argv[1], checkpoint_interval=500, log_interval=250)
returns = np.stack([np.stack([result.returns for _, result in member]) for member in evaluation.evaluations])
np.savez(sys.argv[2], params=fleet.q_net.flat().numpy(), returns=returns,
         loss=fleet.logs.frame(0).query("tag == 'train/loss'")["value"].to_numpy())
"""


def test_killed_fleet_resumes_bit_identical(tmp_path: Path) -> None:
    script = tmp_path / "run.py"
    script.write_text(RESUME_SCRIPT)
    command = [sys.executable, str(script)]
    subprocess.run([*command, str(tmp_path / "straight"), str(tmp_path / "straight.npz")], check=True)
    # the same run, killed with SIGKILL after its first checkpoint, then started again with the same command
    resumed = [*command, str(tmp_path / "killed"), str(tmp_path / "resumed.npz")]
    process = subprocess.Popen(resumed)
    checkpoint = tmp_path / "killed" / CHECKPOINT_FILE
    deadline = time.time() + 120
    while not checkpoint.exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    assert process.poll() is None, "the run ended before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (tmp_path / "resumed.npz").exists()
    subprocess.run(resumed, check=True)
    straight, again = np.load(tmp_path / "straight.npz"), np.load(tmp_path / "resumed.npz")
    for key in ("params", "returns", "loss"):
        np.testing.assert_array_equal(straight[key], again[key])


class _Killed(Exception):
    pass


@pytest.mark.parametrize("mode", ["online", "offline"])
def test_each_checkpoint_records_its_progress_beside_it(mode: str, tmp_path: Path) -> None:
    """What a plan reads of a fleet started before (``progress.json``) is what its checkpoint holds."""
    fleet = Fleet("dbrm", "CartPole-v1", seeds=[0, 1], device="cpu", learning_starts=100)
    seen: list[tuple[int, Progress | None]] = []
    save = fleet.save_checkpoint

    def save_then_die(folder: Path) -> Path:
        path = save(folder)
        seen.append((th.load(path, weights_only=False)["num_timesteps"], read_progress(folder)))
        if len(seen) == 2:
            raise _Killed
        return path

    fleet.save_checkpoint = save_then_die  # type: ignore[method-assign]
    with pytest.raises(_Killed):
        if mode == "online":
            fleet.learn(300, checkpoint_dir=tmp_path, checkpoint_interval=100)
        else:
            fleet.learn_offline(random_dataset("CartPole-v1", 500), 300, checkpoint_dir=tmp_path, checkpoint_interval=100)
    assert [(steps, progress.phase, progress.done, progress.total) for steps, progress in seen] == [
        (100, mode, 100, 300),
        (200, mode, 200, 300),
    ]
    # and the wall clock of the work up to it, as the checkpoint holds it
    assert 0 < seen[0][1].seconds < seen[1][1].seconds
    assert seen[1][1].seconds == round(th.load(tmp_path / CHECKPOINT_FILE, weights_only=False)["seconds"], 3)
    acting = tmp_path / "acting"
    collector = Fleet("dqn", "CartPole-v1", seeds=[0, 1], device="cpu")
    collect_datasets(collector, 200, checkpoint_dir=acting, checkpoint_interval=100)
    progress = read_progress(acting)
    assert progress is not None and (progress.phase, progress.done, progress.total) == ("acting", 200, 200)
    assert progress.seconds > 0
    assert read_progress(tmp_path / "nowhere") is None


def test_checkpoint_of_another_fleet_is_refused(tmp_path: Path) -> None:
    Fleet("dbrm", "CartPole-v1", seeds=[0], device="cpu").learn(200, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="another fleet"):
        Fleet("dbrm", "CartPole-v1", seeds=[1], device="cpu").learn(200, checkpoint_dir=tmp_path)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(seeds=[]), "`seeds` is empty"),
        (dict(seeds=[0], vary={"gamma": [0.9]}), "`vary` keys must be among"),
        (dict(seeds=[0], vary={"noise_level": [0.1, 0.2], "residual_weight": [1.0]}), "of one length"),
        (dict(seeds=[0], vary={"p": [6]}), "`p` is a hyperparameter of pnorm_dbrm"),
        (dict(seeds=[0], n_steps=3), "does not support the hyperparameter"),
        (dict(seeds=[0], train_freq=(1, "episode")), "counts steps"),
        (dict(seeds=[0], learning_rate=lambda _: 1e-3), "constant `learning_rate`"),
        (dict(seeds=[True]), "non-negative integers"),
        (dict(seeds=[0], max_episode_steps=0), "`max_episode_steps` must be a positive integer"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(kwargs: dict, match: str, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=match):
        Fleet("dbrm", "CartPole-v1", device="cpu", **kwargs)


def test_non_discrete_action_space_is_refused() -> None:
    with pytest.raises(TypeError, match="Discrete action space"):
        Fleet("dbrm", "Pendulum-v1", seeds=[0], device="cpu")


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_fleet_learns_and_evaluates() -> None:
    fleet = Fleet("dbrm", "CartPole-v1", seeds=[0, 1], device="cuda")
    evaluation = FleetEvaluation("CartPole-v1", n_evals=2, n_episodes=5)
    fleet.learn(1_500, evaluation=evaluation)
    assert fleet.q_net.weights[0].device.type == "cuda"
    assert len(evaluation.evaluations[1]) == 2
