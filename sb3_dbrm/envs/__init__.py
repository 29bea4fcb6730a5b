"""Environments of the thesis, registered with gymnasium under the ``sb3_dbrm/`` namespace."""

import gymnasium as gym

from sb3_dbrm.envs.chain import ChainMDPEnv
from sb3_dbrm.envs.counterexamples import BairdStarEnv, TwoStateCounterexampleEnv
from sb3_dbrm.envs.noisy import DEFAULT_NOISE_LEVEL, NOISY_ENVS
from sb3_dbrm.wrappers.double_sample import register_step_state

# A step of these envs changes only `state`: DoubleSampleWrapper snapshots them without copying
for _env_class in (ChainMDPEnv, TwoStateCounterexampleEnv, BairdStarEnv):
    register_step_state(_env_class, ("state",))


def register_envs() -> None:
    """
    Register this package's environment ids (called on ``import sb3_dbrm``).

    Idempotent: ids already in gymnasium's registry are left alone, so importing twice (or
    rl-zoo3's ``--gym-packages sb3_dbrm`` after an import) neither warns nor fails. Entry points
    are strings: ``gym.make`` imports an env's module, and a pickled spec finds it in a subprocess.
    """
    specs: dict[str, dict] = {
        "sb3_dbrm/ChainMDP-v0": {"entry_point": "sb3_dbrm.envs.chain:ChainMDPEnv"},
        # one transition per episode from a uniformly drawn state: the data distribution of Example A.1
        "sb3_dbrm/TwoStateCounterexample-v0": {
            "entry_point": "sb3_dbrm.envs.counterexamples:TwoStateCounterexampleEnv",
            "max_episode_steps": 1,
        },
        # continuing task; episodes restart from the behaviour policy's stationary distribution
        "sb3_dbrm/BairdStar-v0": {"entry_point": "sb3_dbrm.envs.counterexamples:BairdStarEnv", "max_episode_steps": 1000},
    }
    for env_id, base_id in NOISY_ENVS.items():
        base = gym.spec(base_id)
        specs[env_id] = {
            "entry_point": "sb3_dbrm.envs.noisy:make_noisy_env",
            "max_episode_steps": base.max_episode_steps,
            "reward_threshold": base.reward_threshold,
            "kwargs": {"base_id": base_id, "noise_level": DEFAULT_NOISE_LEVEL},
        }
    for env_id, spec_kwargs in specs.items():
        if env_id not in gym.registry:
            gym.register(env_id, **spec_kwargs)
