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
