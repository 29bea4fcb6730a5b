# Beyond the thesis, hypothesis H2 of the factor study: OpenAI Baselines deepq's exploration schedule,
# ε from 1.0 to 0.02 linearly over the first 10% of training, then 0.02, instead of the thesis's stated
# 0.1 to 0.02 over the whole run. The thesis's other settings are deepq's defaults, so its code may have kept
# this one too. Everything else is the on-policy experiment's (onpolicy.yml), whose runs are the other arm.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_exploration.yml --out results
name: factors_exploration
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000
grid:
  algo: [dqn, dbrm]
  env: [Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dqn:   # onpolicy.yml's, but the schedule
    learning_rate: 5.0e-4
    buffer_size: 50000
    learning_starts: 1000
    batch_size: 32
    gamma: 0.99
    train_freq: 1
    gradient_steps: 1
    target_update_interval: 500
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
    policy_kwargs: {net_arch: [64, 64], activation_fn: tanh}
  dbrm:   # the thesis's settings (filled by thesis_settings), but the schedule
    exploration_fraction: 0.1
    exploration_initial_eps: 1.0
    exploration_final_eps: 0.02
