"""The thesis's training settings (Section 4.1) as keyword arguments, for DQN and DBRM alike."""

from typing import Any

from torch import nn

# MLP 64-64 tanh (4.1.2); ε-greedy 0.1 → 0.02 linearly over the run (4.1.3); buffer 50 000, batch 32,
# Adam 5e-4, γ 0.99, learning after 1 000 samples (4.1.4). One update per step is our choice.
THESIS_HYPERPARAMS: dict[str, Any] = dict(
    learning_rate=5e-4,
    buffer_size=50_000,
    learning_starts=1_000,
    batch_size=32,
    gamma=0.99,
    train_freq=1,
    gradient_steps=1,
    exploration_fraction=1.0,
    exploration_initial_eps=0.1,
    exploration_final_eps=0.02,
    policy_kwargs=dict(net_arch=[64, 64], activation_fn=nn.Tanh),
)
# Q-learning's target network is updated every 500 training steps (4.1.4); SB3's DQN keeps its Huber loss.
THESIS_DQN_HYPERPARAMS: dict[str, Any] = dict(THESIS_HYPERPARAMS, target_update_interval=500)

# The defaults study's stage-1 winner (docs/defaults.md, results/defaults/REPORT.md), candidate `dueling_explore`: the
# thesis's settings with a dueling Q-head (V and A one linear layer each on the 64-64 tanh trunk, glorot-initialized)
# and deepq's ε schedule (1.0 -> 0.02 over the first 10% of the run). It learned Acrobot-v1 on 9 of the study's 10
# seeds at 100k steps, against 2 of 10 for the thesis's settings, but only 7 of 10 held-out seeds; stage 2 started
# from it. Not for SB3's DQN policy, which has no Q-head options.
DUELING_EXPLORE_HYPERPARAMS: dict[str, Any] = dict(
    THESIS_HYPERPARAMS,
    exploration_fraction=0.1,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.02,
    policy_kwargs=dict(net_arch=[64, 64], activation_fn=nn.Tanh, dueling=True, head_net_arch=[], head_init="glorot"),
)
# The defaults study's stage-2 winner, `de_batch128` (results/defaults2/REPORT.md): `dueling_explore` with minibatches of
# 128. DBRM's and DSBRM's class defaults, written out: DBRM("MlpPolicy", env) trains as DBRM("MlpPolicy", env,
# **DEFAULTS_STUDY_HYPERPARAMS) does. residual_weight stays 1: this is DBRM.
DEFAULTS_STUDY_HYPERPARAMS: dict[str, Any] = dict(DUELING_EXPLORE_HYPERPARAMS, batch_size=128)
