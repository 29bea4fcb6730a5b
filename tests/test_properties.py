"""
Property-based tests (hypothesis): random bad input to the spec loader, the zoo's hyperparameter checks and the
constructors gives only the documented errors, and leaves no file behind.
"""

import argparse
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sb3_dbrm import DBRM, PNormDBRM
from sb3_dbrm.common.checks import DQN_RULES
from sb3_dbrm.experiments import SpecError, load_spec
from sb3_dbrm.experiments.sweep import main as sweep_main
from sb3_dbrm.wrappers import RandomActionWrapper
from sb3_dbrm.zoo import ZooConfigError, ZooExperimentManager

EXAMPLES = int(os.environ.get("HYPOTHESIS_EXAMPLES", 150))
PROPERTY = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# What a YAML file can hold, small numbers included (a huge buffer_size is not bad input, only a slow one)
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-1_000, 2_000),
    st.floats(allow_nan=True, allow_infinity=True, width=32).map(float),
    st.text(max_size=8),
    st.sampled_from(["CartPole-v1", "dqn", "dbrm", "pnorm_dbrm", "MlpPolicy", "tanh", "1e-3", "0.3", "step", "episode"]),
)
keys = st.text(max_size=6) | st.sampled_from(["CartPole-v1", "algo", "env", "seed", "net_arch", "p"])
values = st.one_of(
    scalars,
    st.lists(scalars | st.lists(scalars, max_size=2) | st.dictionaries(keys, scalars, max_size=2), max_size=3),
    st.dictionaries(keys, scalars | st.lists(scalars, max_size=2), max_size=3),
)

TINY_SPEC: dict[str, Any] = {
    "name": "tiny",
    "n_timesteps": 150,
    "n_evals": 3,
    "eval_episodes": 3,
    "grid": {"algo": ["dqn", "dbrm"], "env": ["CartPole-v1"], "seed": [0]},
    "hyperparams": {"dqn": {"learning_starts": 50, "target_update_interval": 50}, "dbrm": {"learning_starts": 50}},
}
# Where a bad value may go: every key of the tiny spec, a few more that the format has, and unknown ones
SPEC_PATHS = [
    ("name",),
    ("mode",),
    ("n_timesteps",),
    ("n_timesteps", "CartPole-v1"),
    ("n_evals",),
    ("eval_episodes",),
    ("eval_epsilon",),
    ("eval_max_episode_steps",),
    ("eval_replace_time_limit",),
    ("grid",),
    ("grid", "algo"),
    ("grid", "env"),
    ("grid", "seed"),
    ("grid", "noise_level"),
    ("grid", "p"),
    ("grid", "residual_weight"),
    ("hyperparams",),
    ("hyperparams", "dqn"),
    *(("hyperparams", algo, name) for algo in ("dqn", "dbrm") for name in DQN_RULES),
    ("hyperparams", "dbrm", "residual_weight"),
    ("hyperparams", "dbrm", "loss"),
    ("hyperparams", "dbrm", "policy_kwargs", "net_arch"),
    ("hyperparams", "dbrm", "policy_kwargs", "activation_fn"),
    ("dataset",),
    ("dataset", "n_steps"),
    ("unknown",),
]


def _set(spec: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    node = spec
    for key in path[:-1]:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[path[-1]] = value


@PROPERTY
@given(changes=st.lists(st.tuples(st.sampled_from(SPEC_PATHS), values), min_size=1, max_size=3))
def test_spec_loader_refuses_bad_specs_with_a_spec_error_and_writes_nothing(changes):
    spec = yaml.safe_load(yaml.safe_dump(TINY_SPEC))
    for path, value in changes:
        _set(spec, path, value)
    with tempfile.TemporaryDirectory() as folder:
        spec_path = Path(folder) / "spec.yml"
        spec_path.write_text(yaml.safe_dump(spec))
        try:
            load_spec(spec_path)
        except SpecError as error:
            # the command line says the same, exits 2 and writes nothing
            assert sweep_main([str(spec_path), "--out", str(Path(folder) / "out"), "--no-progress"]) == 2
            assert str(error)
        assert [path.name for path in Path(folder).iterdir()] == ["spec.yml"]


@PROPERTY
@given(raw=values)
def test_spec_loader_refuses_any_yaml_document(raw):
    with tempfile.TemporaryDirectory() as folder:
        spec_path = Path(folder) / "spec.yml"
        spec_path.write_text(yaml.safe_dump(raw))
        with pytest.raises(SpecError):
            load_spec(spec_path)
        assert [path.name for path in Path(folder).iterdir()] == ["spec.yml"]


ZOO_KEYS = [
    *DQN_RULES,
    "n_timesteps",
    "policy",
    "n_envs",
    "normalize",
    "env_kwargs",
    "frame_stack",
    "residual_weight",
    "loss",
    "p",
]


@PROPERTY
@given(
    algo=st.sampled_from(["dbrm", "pnorm_dbrm", "dqn"]),
    entry=st.dictionaries(st.sampled_from([*ZOO_KEYS, "tau", "learning_rat"]), values, min_size=1, max_size=4),
)
def test_zoo_hyperparameter_checks_refuse_bad_entries_with_a_zoo_config_error(algo, entry):
    # the entry over a valid one (policy and a short run), as a user's -conf file
    entry = {"policy": "MlpPolicy", "n_timesteps": 100, "buffer_size": 1_000, **entry}
    for key in ("policy_kwargs", "replay_buffer_kwargs", "env_kwargs", "normalize"):
        entry.pop(key, None)  # rl-zoo3 evaluates these strings as Python: not for random text
    with tempfile.TemporaryDirectory() as folder:
        conf = Path(folder) / "conf.yml"
        conf.write_text(yaml.safe_dump({"CartPole-v1": entry}))
        logs = Path(folder) / "logs"
        try:
            manager = ZooExperimentManager(
                argparse.Namespace(), algo, "CartPole-v1", str(logs), eval_freq=-1, seed=0, verbose=0, config=str(conf)
            )
            hyperparams, _ = manager.read_hyperparameters()
            manager._preprocess_hyperparams(hyperparams)
        except ZooConfigError:
            assert not logs.exists()
            return
        # accepted: it builds a model
        model, _ = manager.setup_experiment()
        model.get_env().close()


CONSTRUCTOR_KEYS = [*(key for key in DQN_RULES if key not in ("tau", "target_update_interval", "verbose")), "residual_weight"]
numbers = st.one_of(
    st.integers(-5, 3_000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([np.int64(6), np.float32(0.5), np.float64(-1.0), True, False, None, "0.3", "6", (4, "step"), [1, "x"]]),
)


@PROPERTY
@given(
    model_class=st.sampled_from([DBRM, PNormDBRM]),
    kwargs=st.dictionaries(st.sampled_from([*CONSTRUCTOR_KEYS, "p", "loss", "tau"]), numbers | scalars, max_size=4),
)
def test_constructors_refuse_bad_values_with_a_value_error(model_class, kwargs, tmp_path_factory):
    if model_class is DBRM:
        kwargs.pop("p", None)
    else:
        kwargs.pop("loss", None)
    log = tmp_path_factory.mktemp("tb")
    kwargs = {"buffer_size": 500, **kwargs}
    try:
        model = model_class("MlpPolicy", "CartPole-v1", tensorboard_log=str(log), **kwargs)
    except ValueError as error:
        assert "`" in str(error)  # names the parameter
        assert list(log.iterdir()) == []
        return
    assert model.gamma <= 1 and model.batch_size >= 1 and math.isfinite(model.residual_weight)


@PROPERTY
@given(noise_level=numbers | scalars)
def test_random_action_wrapper_refuses_bad_noise_levels_with_a_value_error(noise_level):
    try:
        wrapper = RandomActionWrapper(gym.make("CartPole-v1"), noise_level)
    except ValueError as error:
        assert "`noise_level` must be a number in [0, 1]" in str(error)
        return
    assert 0.0 <= wrapper.noise_level <= 1.0 and type(wrapper.noise_level) is float
