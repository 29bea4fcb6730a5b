"""A fleet's checkpoints: unreadable ones are clear errors, good ones are never lost, save and load round-trip."""

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sb3_dbrm.fleet.checkpoint_files as checkpoint_files
from sb3_dbrm.fleet import Fleet
from sb3_dbrm.fleet.checkpoint_files import CheckpointError, previous_path
from sb3_dbrm.fleet.fleet import CHECKPOINT_FILE, VARY_KEYS
from sb3_dbrm.fleet.networks import StackedAdam


def small_fleet(**kwargs: Any) -> Fleet:
    return Fleet("dbrm", "CartPole-v1", seeds=[0, 1], device="cpu", learning_starts=50, **kwargs)


@pytest.mark.parametrize("damage", ["truncated", "corrupted", "empty"])
@pytest.mark.parametrize("older", [True, False])
def test_an_unreadable_checkpoint_is_a_one_line_error_naming_it(damage: str, older: bool, tmp_path: Path) -> None:
    small_fleet().learn(100, checkpoint_dir=tmp_path, checkpoint_interval=50)
    path = tmp_path / CHECKPOINT_FILE
    assert previous_path(path).exists()  # the checkpoint before the last
    if not older:
        previous_path(path).unlink()
    data = path.read_bytes()
    damaged = {"truncated": data[: len(data) // 2], "corrupted": data[:100] + bytes(1_000) + data[1_100:], "empty": b""}
    path.write_bytes(damaged[damage])
    with pytest.raises(CheckpointError) as raised:
        small_fleet().learn(100, checkpoint_dir=tmp_path, checkpoint_interval=50)
    message = str(raised.value)
    assert "\n" not in message
    assert str(path) in message and "to start afresh, delete" in message
    assert (f"rename it to {CHECKPOINT_FILE}" in message) == older and ("no older checkpoint" in message) != older
    assert path.read_bytes() == damaged[damage]  # nothing written over it
    if older:  # and the advice works: the checkpoint before resumes
        previous_path(path).rename(path)
        resumed = small_fleet().learn(100, checkpoint_dir=tmp_path, checkpoint_interval=50)
        straight = small_fleet().learn(100)
        assert th.equal(resumed.q_net.flat(), straight.q_net.flat())


def test_a_failed_write_leaves_the_last_good_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fleet = small_fleet()
    fleet.learn(60, checkpoint_dir=tmp_path, checkpoint_interval=60)
    path = tmp_path / CHECKPOINT_FILE
    good = path.read_bytes()
    save = th.save

    def save_half_then_fail(state: Any, file: Any) -> None:
        save(state, file)
        file.truncate(file.tell() // 2)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint_files.th, "save", save_half_then_fail)
    with pytest.raises(OSError, match="No space left"):
        fleet.save_checkpoint(tmp_path)
    assert path.read_bytes() == good
    assert sorted(file.name for file in tmp_path.iterdir()) == sorted(
        [CHECKPOINT_FILE, previous_path(path).name, "progress.json"]
    )


def _assert_same(a: Any, b: Any, where: str = "state") -> None:
    """Two checkpoint states, equal to the bit (tensors, arrays, nested containers)."""
    if isinstance(a, th.Tensor):
        assert isinstance(b, th.Tensor) and a.shape == b.shape and a.dtype == b.dtype, where
        assert th.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), where  # NaN equals NaN here


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    algo=st.sampled_from(["dqn", "dbrm"]),
    n_seeds=st.integers(1, 3),
    steps=st.integers(1, 120),
    two_rates=st.booleans(),
)
def test_checkpoint_save_load_save_round_trips(algo: str, n_seeds: int, steps: int, two_rates: bool, tmp_path: Path) -> None:
    """A fleet resumed from its checkpoint holds that state to the bit: saved again, it writes the same state."""
    folder = tmp_path / f"{algo}-{n_seeds}-{steps}-{two_rates}"
    vary = {"learning_rate": [5e-4, 1e-3]} if two_rates else None

    def make() -> Fleet:
        return Fleet(algo, "CartPole-v1", seeds=range(n_seeds), vary=vary, device="cpu", learning_starts=40)

    # a log dump at the last step, so that the resumed run's end (no step left) dumps nothing more
    make().learn(steps, checkpoint_dir=folder / "first", checkpoint_interval=steps, log_interval=steps)
    resumed = make()
    resumed.learn(steps, checkpoint_dir=folder / "first", log_interval=steps)  # at its end: saved again, nothing done
    first = checkpoint_files.load_state(previous_path(folder / "first" / CHECKPOINT_FILE))
    again = checkpoint_files.load_state(folder / "first" / CHECKPOINT_FILE)
    first.pop("seconds"), again.pop("seconds")
    _assert_same(first, again)
    assert resumed.num_timesteps == steps and resumed.n_updates == max(0, steps - 40)


def test_a_checkpoint_written_before_the_flat_adam_loads(tmp_path: Path) -> None:
    """Checkpoints written with torch's Adam state (before the moments were kept flat) resume with their moments."""
    fleet = small_fleet()
    fleet.learn(80)
    params = [param.detach().clone().requires_grad_() for param in fleet.q_net.stacked_parameters()]
    torch_adam = th.optim.Adam(params, lr=5e-4)
    for param in params:
        param.grad = th.randn_like(param)
    torch_adam.step()
    old = {"torch_adam": torch_adam.state_dict(), "exp_avgs": [], "exp_avg_sqs": [], "step": 1}
    fleet.optimizer.load_state_dict(old)
    for i, param in enumerate(params):
        state = torch_adam.state[param]
        assert th.equal(fleet.optimizer.moments(i)[0], state["exp_avg"])
        assert th.equal(fleet.optimizer.moments(i)[1], state["exp_avg_sq"])
    assert fleet.optimizer.step_count == 1 and float(fleet.optimizer._flat[2]) == 1.0


@settings(max_examples=30, deadline=None)
@given(
    seeds=st.lists(st.one_of(st.integers(-2, 20), st.booleans()), max_size=3),
    vary=st.dictionaries(
        st.sampled_from([*VARY_KEYS, "gamma", "batch_size"]),
        st.lists(st.sampled_from([0.0, 0.1, 0.5]), max_size=3),
        max_size=3,
    ),
)
def test_settings_are_refused_or_give_the_members_they_describe(seeds: list, vary: dict) -> None:
    """Seeds and ``vary`` (the docs' rules, written out here): the first rule broken is the error, else the members."""
    lengths = {len(values) for values in vary.values()}
    vary = {key: [value if key != "learning_rate" else 1e-3 + value for value in values] for key, values in vary.items()}
    if not seeds:
        expected = "`seeds` is empty"
    elif any(isinstance(seed, bool) or seed < 0 for seed in seeds):
        expected = "non-negative integers"
    elif set(vary) - set(VARY_KEYS):
        expected = "`vary` keys must be among"
    elif len(lengths) > 1 or 0 in lengths:
        expected = "of one length"
    elif "p" in vary:
        expected = "`p` is a hyperparameter of pnorm_dbrm"
    else:
        expected = None
    if expected is not None:
        with pytest.raises(ValueError, match=expected):
            Fleet("dbrm", "CartPole-v1", seeds=seeds, vary=vary, device="cpu")
        return
    fleet = Fleet("dbrm", "CartPole-v1", seeds=seeds, vary=vary, device="cpu")
    n_variants = next(iter(lengths), 1)
    assert fleet.n_members == n_variants * len(seeds)
    # variant-major: member i * len(seeds) + j is variant i with seed j
    assert fleet.seeds == [int(seed) for _ in range(n_variants) for seed in seeds]
    noise = vary.get("noise_level", [0.0] * n_variants)
    assert fleet.noise_levels == [noise[i] for i in range(n_variants) for _ in seeds]
    rates = vary.get("learning_rate", [5e-4] * n_variants)
    assert fleet.learning_rates == [rates[i] for i in range(n_variants) for _ in seeds]
    betas = vary.get("residual_weight", [1.0] * n_variants)
    expected_betas = [betas[i] for i in range(n_variants) for _ in seeds]
    # one shared β is kept as a float, several as a float32 tensor
    betas_kept = th.as_tensor(fleet.residual_weight, dtype=th.float32).expand(fleet.n_members)
    assert th.equal(betas_kept, th.tensor(expected_betas, dtype=th.float32))
    fleet.close()


def test_flat_adam_refuses_parameters_outside_its_buffer() -> None:
    storage = th.zeros(32)
    with pytest.raises(ValueError, match="view of `storage`"):
        StackedAdam([th.zeros(2, 1, 2)], [1e-3, 1e-3], storage=storage, grad_storage=th.zeros(32))
