"""A DSBRM fleet member is DSBRM: its updates, its second samples, its checkpoints, its saved model, its sweep runs."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

from sb3_dbrm import DSBRM
from sb3_dbrm.common.buffers import DoubleSampleReplayBuffer, DoubleSampleReplayBufferSamples
from sb3_dbrm.experiments import load_spec, parse_spec, run_sweep
from sb3_dbrm.experiments.fleet_runs import fleet_supports, group_runs
from sb3_dbrm.experiments.runs import make_env
from sb3_dbrm.fleet.buffers import FleetDoubleBatch
from sb3_dbrm.fleet.evaluation import FleetEvaluation
from sb3_dbrm.fleet.fleet import Fleet
from sb3_dbrm.fleet.networks import clip_member_grad_norms
from sb3_dbrm.wrappers.double_sample import SECOND_SAMPLE_KEY

SPECS = Path(__file__).resolve().parents[1] / "sb3_dbrm" / "experiments" / "specs"
# one per member of the update test: members 1 and 4 clip (with β = 1 and β = 0.5), 0, 2, 3 and 5 do not
REWARD_SCALES = [0.01, 30.0, 1.0, 0.01, 30.0, 1.0]


def random_double_batch(fleet: Fleet, seed: int) -> FleetDoubleBatch:
    """A batch per member whose second samples differ from the first; larger rewards clip some members."""
    generator = th.Generator().manual_seed(seed)
    k, b, d = fleet.n_members, fleet.batch_size, fleet.obs_dim
    scales = th.tensor(REWARD_SCALES).repeat_interleave(k // len(REWARD_SCALES)).view(k, 1, 1)

    def draw(*shape: int) -> th.Tensor:
        return th.randn(*shape, generator=generator)

    return FleetDoubleBatch(
        draw(k, b, d),
        th.randint(int(fleet.action_space.n), (k, b, 1), generator=generator),
        draw(k, b, d),
        (th.rand(k, b, 1, generator=generator) < 0.2).float(),
        draw(k, b, 1) * scales,
        draw(k, b, d),
        (th.rand(k, b, 1, generator=generator) < 0.2).float(),
        draw(k, b, 1) * scales,
    )


def member_samples(batch: FleetDoubleBatch, k: int) -> DoubleSampleReplayBufferSamples:
    return DoubleSampleReplayBufferSamples(
        batch.observations[k],
        batch.actions[k],
        batch.next_observations[k],
        batch.dones[k],
        batch.rewards[k],
        None,
        batch.second_next_observations[k],
        batch.second_dones[k],
        batch.second_rewards[k],
    )


def stacked_member(tensors: list[th.Tensor], k: int) -> th.Tensor:
    """Member k's entries of stacked (K, in, out) weights and (K, 1, out) biases, flat in SB3's order and shapes."""
    return th.cat([(t[k].T if i % 2 == 0 else t[k, 0]).flatten() for i, t in enumerate(tensors)])


def sb3_params(model: DSBRM) -> th.Tensor:
    return th.cat([param.detach().flatten() for param in model.q_net.parameters()])


@pytest.mark.parametrize("backprop", [True, False], ids=["by_hand", "autograd"])
def test_updates_equal_dsbrm_train(backprop: bool) -> None:
    """
    Each update of member k equals DSBRM.train() on the same weights and batch (both samples), Adam included: bit for
    bit with the backward pass by hand; to the last bits with autograd's (its batched products' backward multiplies
    in another memory layout than ``F.linear``'s backward does).
    """
    # members 0-2 with β = 1, 3-5 with β = 0.5, each with its own reward scale
    fleet = Fleet(
        "dsbrm",
        "CartPole-v1",
        seeds=[0, 1, 2],
        vary={"residual_weight": [1.0, 0.5]},
        max_grad_norm=2.0,
        backprop=backprop,
        device="cpu",
    )
    assert (fleet._backprop is not None) == backprop
    models = [fleet.member(k) for k in range(fleet.n_members)]
    assert all(type(model) is DSBRM for model in models)
    assert [model.residual_weight for model in models] == [1.0] * 3 + [0.5] * 3
    for model in models:
        model.set_logger(configure(None, []))
    clipped = set()
    for step in range(30):
        batch = random_double_batch(fleet, step)
        losses, _, _ = fleet.member_losses(batch)
        grads = th.autograd.grad(losses.sum(), fleet.q_net.stacked_parameters())
        norms = clip_member_grad_norms([grad.clone() for grad in grads], fleet.max_grad_norm)
        clipped.update(int(k) for k in th.nonzero(norms > fleet.max_grad_norm).flatten())
        fleet.update(batch)
        for k, model in enumerate(models):
            model.replay_buffer.sample = lambda *args, k=k, batch=batch, **kwargs: member_samples(batch, k)
            model.train(gradient_steps=1, batch_size=fleet.batch_size)
        # every update: the weights, read from the fleet's own tensors, and Adam's moments (autograd: to 1e-6, and the
        # moments to 1e-4 of their scale)
        for k, model in enumerate(models):
            atol = 0 if backprop else 1e-6
            th.testing.assert_close(stacked_member(fleet.q_net.stacked_parameters(), k), sb3_params(model), rtol=0, atol=atol)
            states = [model.policy.optimizer.state[param] for param in model.q_net.parameters()]
            for index, key in enumerate(("exp_avg", "exp_avg_sq")):
                mine = stacked_member([fleet.optimizer.moments(i)[index] for i in range(len(states))], k)
                theirs = th.cat([state[key].flatten() for state in states])
                th.testing.assert_close(mine, theirs, rtol=0, atol=0 if backprop else 1e-4 * float(theirs.abs().max()))
    assert {1, 4} <= clipped and not clipped & {0, 3}, "the test must clip some members and not others, at either β"
    # the loss is DSBRM's, not DBRM's mean δ'² (the second samples differ from the first)
    batch = random_double_batch(fleet, 99)
    dsbrm_loss = models[0]._batch_loss(member_samples(batch, 0))[0]
    th.testing.assert_close(fleet.member_losses(batch)[0][0], dsbrm_loss.detach(), rtol=1e-5, atol=1e-6)
    assert not th.isclose(dsbrm_loss, fleet.member_losses(batch)[1][0].square().mean())


def replay_through_dsbrm_env(env_id: str, noise: float, seed: int, arrays: dict[str, np.ndarray], timeouts: bool) -> None:
    """The stored transitions are those of DSBRM's env stack (runs.make_env) replayed with the stored actions."""
    env = make_env(env_id, noise, double_sample=True)
    observation, _ = env.reset(seed=seed)
    for t, action in enumerate(arrays["actions"]):
        np.testing.assert_array_equal(arrays["observations"][t], observation)
        observation, reward, terminated, truncated, info = env.step(action)
        second = info[SECOND_SAMPLE_KEY]
        np.testing.assert_array_equal(arrays["next_observations"][t], observation)
        assert arrays["rewards"][t] == reward
        np.testing.assert_array_equal(arrays["second_next_observations"][t], second["next_observation"])
        assert arrays["second_rewards"][t] == second["reward"]
        assert second["truncated"] == truncated  # one time limit for both
        assert arrays["second_dones"][t] == (second["terminated"] or (second["truncated"] and not timeouts))
        if terminated or truncated:
            observation, _ = env.reset()


@pytest.mark.parametrize(
    "env_id, noise_levels, timeouts",
    [("CartPole-v1", [0.0, 0.3], True), ("MountainCar-v0", [0.0, 0.3], False), ("sb3_dbrm/NoisyCartPole-v1", [0.0], True)],
)
def test_second_samples_are_dsbrms(env_id: str, noise_levels: list[float], timeouts: bool) -> None:
    """
    Each member's second samples are those of DoubleSampleWrapper over its noise wrapper, with their own noise draws:
    equal to the first sample without noise on a deterministic env, independent of it (differing sometimes) with.
    """
    steps = 450  # MountainCar: two time limits under random actions
    fleet = Fleet(
        "dsbrm",
        env_id,
        seeds=[3, 4],
        vary={"noise_level": noise_levels},
        learning_starts=10_000,
        replay_buffer_kwargs={"handle_timeout_termination": timeouts},
        device="cpu",
    )
    fleet.learn(steps)
    for k in range(fleet.n_members):
        arrays = fleet.buffer.member_arrays(k)
        assert len(arrays["actions"]) == steps
        replay_through_dsbrm_env(env_id, fleet.noise_levels[k], fleet.seeds[k], arrays, timeouts)
        same = (arrays["second_next_observations"] == arrays["next_observations"]).all(axis=1)
        if fleet.env.noise_levels[k] == 0:
            assert same.all()
            np.testing.assert_array_equal(arrays["second_rewards"], arrays["rewards"])
            np.testing.assert_array_equal(arrays["second_dones"], arrays["dones"])
        else:
            assert 0.02 < 1 - same.mean() < 0.5, "independent noise: s'' differs from s' in some transitions, not all"
    if env_id == "MountainCar-v0":
        assert fleet.buffer.member_arrays(0)["second_dones"].sum() == 2  # the truncations, stored as terminal


class Interrupt(Exception):
    pass


def run_fleet(checkpoint_dir: Path, stop_at: int | None = None) -> Fleet:
    fleet = Fleet(
        "dsbrm",
        "CartPole-v1",
        seeds=[0, 1],
        vary={"noise_level": [0.2, 0.4]},
        learning_starts=50,
        buffer_size=250,
        device="cpu",
    )
    evaluation = FleetEvaluation("CartPole-v1", n_evals=3, n_episodes=2)

    def recorder(step: int, *transition: np.ndarray) -> None:
        if step == stop_at:
            raise Interrupt

    fleet.learn(400, evaluation=evaluation, checkpoint_dir=checkpoint_dir, checkpoint_interval=100, recorder=recorder)
    return fleet


def test_interrupted_fleet_resumes_bit_identical(tmp_path: Path) -> None:
    straight = run_fleet(tmp_path / "straight")
    with pytest.raises(Interrupt):
        run_fleet(tmp_path / "interrupted", stop_at=260)  # stopped after the checkpoint of step 200
    resumed = run_fleet(tmp_path / "interrupted")
    th.testing.assert_close(resumed.q_net.flat(), straight.q_net.flat(), rtol=0, atol=0)
    th.testing.assert_close(resumed.buffer.data, straight.buffer.data, rtol=0, atol=0)
    for k in range(straight.n_members):
        for tag in ("train/loss", "rollout/ep_rew_mean"):
            query = f"tag == '{tag}'"
            np.testing.assert_array_equal(
                resumed.logs.frame(k).query(query)["value"], straight.logs.frame(k).query(query)["value"]
            )
    assert resumed._second_noise.get_state()["generators"] == straight._second_noise.get_state()["generators"]


def test_saved_member_loads_with_dsbrm_and_predicts_identically(tmp_path: Path) -> None:
    fleet = Fleet("dsbrm", "Acrobot-v1", seeds=[0, 1], vary={"noise_level": [0.2]}, learning_starts=200, device="cpu")
    fleet.learn(500)
    files = fleet.save(tmp_path)
    assert json.loads((tmp_path / "fleet.json").read_text())["algo"] == "dsbrm"
    observations = np.random.default_rng(0).normal(size=(64, 6)).astype(np.float32)
    greedy = fleet.q_values(th.as_tensor(observations).unsqueeze(0).expand(fleet.n_members, -1, -1)).argmax(2)
    for k, file in enumerate(files):
        loaded = DSBRM.load(file, device="cpu")
        assert type(loaded) is DSBRM
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], greedy[k].numpy())
    # a member goes on as an ordinary DSBRM, its replay buffer holding both samples
    model = fleet.member(1)
    replay = model.replay_buffer
    assert isinstance(replay, DoubleSampleReplayBuffer) and replay.size() == 500
    arrays = fleet.buffer.member_arrays(1)
    np.testing.assert_array_equal(replay.second_next_observations[:500, 0], arrays["second_next_observations"])
    np.testing.assert_array_equal(replay.second_dones[:500, 0], arrays["second_dones"])
    model.learn(50, reset_num_timesteps=False)


def test_an_env_without_second_samples_is_refused() -> None:
    # CartPole-v0 has no batched fleet env: its SyncFleetEnv steps gymnasium envs and has no sample_next
    with pytest.raises(ValueError, match=r"second next state.*sample_next"):
        Fleet("dsbrm", "CartPole-v0", seeds=[0], device="cpu")
    fleet = Fleet("dsbrm", "CartPole-v1", seeds=[0], device="cpu")
    with pytest.raises(ValueError, match="datasets lack"):
        fleet.learn_offline([], 10)


def test_fleet_supports_dsbrm_runs_of_the_noise_specs() -> None:
    for name in ("noise_envs.yml", "mountaincar_noise.yml"):
        runs = [run for run in load_spec(SPECS / name).runs if run.algo == "dsbrm"]
        assert runs and all(fleet_supports(run) for run in runs)
        # one fleet per env: 5 noise levels x 10 seeds
        assert sorted({len(group.runs) for group in group_runs(runs)}) == [50]
    raw = {"name": "sync", "n_timesteps": 100, "grid": {"algo": ["dsbrm", "dbrm"], "env": ["CartPole-v0"]}}
    assert {run.algo: fleet_supports(run) for run in parse_spec(raw).runs} == {"dsbrm": False, "dbrm": True}


def test_sweep_trains_dsbrm_runs_in_a_fleet(tmp_path: Path) -> None:
    raw = {
        "name": "tiny",
        "n_timesteps": 150,
        "n_evals": 2,
        "eval_episodes": 2,
        "grid": {"algo": ["dsbrm"], "env": ["MountainCar-v0"], "noise_level": [0.0, 0.3], "seed": [0, 1]},
        "hyperparams": {"dsbrm": {"learning_starts": 50, "buffer_size": 1_000}},
    }
    report = run_sweep(parse_spec(raw), tmp_path, workers=1, progress=False, engine="fleet")
    assert [outcome.status for outcome in report.outcomes] == ["done"] * 4
    for outcome in report.outcomes:
        folder = tmp_path / "tiny" / outcome.task_id
        assert json.loads((folder / "done.json").read_text())["engine"] == "fleet"
        assert type(DSBRM.load(folder / "model.zip", device="cpu")) is DSBRM
