"""
OpenAI Baselines' ``deepq.learn`` (2019), the code the thesis most likely ran, as keyword arguments of this project's
classes: the thesis's stated settings (:mod:`sb3_dbrm.common.thesis`) with deepq's other defaults.

The thesis's settings (Section 4.1) are those of ``deepq.learn``; what deepq does beyond them is written here, each
with the line of Baselines it comes from (``docs/deepq.md`` has the whole table: each setting, deepq's default, the
thesis's text and what the ``deepq`` profile runs). Where the thesis's text states a value that deepq's code can take
(``gamma``), the thesis's value is kept. deepq's schedule of ε, 1.0 to 0.02 over the first 10% of the run, replaces the
text's 0.1 to 0.02 over the run: ``learn`` starts ε at 1.0 whatever its arguments, and the text's two numbers are
its two arguments, ``exploration_fraction=0.1`` and ``exploration_final_eps=0.02``.
"""

from typing import Any

from torch import nn

from sb3_dbrm.common.best_checkpoint import CHECKPOINT_FREQ
from sb3_dbrm.common.heads import BASELINES_Q_HEAD, BASELINES_TRUNK
from sb3_dbrm.common.thesis import THESIS_DQN_HYPERPARAMS, THESIS_HYPERPARAMS

# the Baselines commit read (its master, 2020-01-31; baselines/deepq unchanged since 2019-08-06)
BASELINES_COMMIT = "ea25b9e8b234e6ee1bca43083f8f3cf974143998"

# deepq's network, network="mlp" with build_q_func's defaults: the trunk mlp(num_layers=2, num_hidden=64,
# activation=tf.tanh) (baselines/common/models.py:75) with orthogonal weights of gain sqrt(2) (models.py:96), then
# build_q_func(hiddens=[256], dueling=True, layer_norm=False) (baselines/deepq/models.py:5): a dueling head, each
# stream a 256-unit ReLU layer, glorot-initialized (tf.contrib.layers.fully_connected's default)
DEEPQ_POLICY_KWARGS: dict[str, Any] = dict(net_arch=[64, 64], activation_fn=nn.Tanh, **BASELINES_Q_HEAD, **BASELINES_TRUNK)

# What deepq.learn runs beyond the thesis's settings, for every arm:
DEEPQ_CHANGES: dict[str, Any] = dict(
    # LinearSchedule(int(exploration_fraction * total_timesteps), initial_p=1.0, final_p=exploration_final_eps),
    # exploration_fraction=0.1, exploration_final_eps=0.02 (baselines/deepq/deepq.py:101-102, 231-233)
    exploration_fraction=0.1,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.02,
    policy_kwargs=DEEPQ_POLICY_KWARGS,
    # replay_buffer.add(obs, action, rew, new_obs, float(done)) with gym's done, True at the time limit (deepq.py:283)
    replay_buffer_kwargs=dict(handle_timeout_termination=False),
    # build_train(..., grad_norm_clipping=10) (deepq.py:207); clip_by_norm per variable there (build_graph.py:416-421),
    # the norm of all of them together here (SB3's clip_grad_norm_)
    max_grad_norm=10,
)
# DBRM, PNormDBRM and DSBRM under deepq
DEEPQ_HYPERPARAMS: dict[str, Any] = {**THESIS_HYPERPARAMS, **DEEPQ_CHANGES}
# the Q-learning arm: build_train's double_q=True (baselines/deepq/build_graph.py:318), so Double DQN, with the target
# network updated every target_network_update_freq=500 steps (deepq.py:110) and the Huber loss (build_graph.py:412)
DEEPQ_Q_LEARNING = "double_dqn"
DEEPQ_DQN_HYPERPARAMS: dict[str, Any] = {**THESIS_DQN_HYPERPARAMS, **DEEPQ_CHANGES}
# checkpoint_freq=10000 (deepq.py:106): the model of the best mean training return restored at the end (deepq.py:318-330)
DEEPQ_CHECKPOINT_FREQ = CHECKPOINT_FREQ
