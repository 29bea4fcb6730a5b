# Beyond the thesis, hypothesis H1 of the factor study: training episodes capped at 1 000 steps instead of the
# envs' registered limits (Acrobot-v1 500, MountainCar-v0 200). The thesis caps its evaluation episodes at 1 000,
# a cap that only means something if its code had lifted the envs' own limits. Evaluation is unchanged.
# Everything else is the on-policy experiment's (onpolicy.yml), whose runs are the other arm.
#   python -m sb3_dbrm run sb3_dbrm/experiments/specs/factors_time_limit.yml --out results
name: factors_time_limit
mode: online
n_timesteps: 60000
n_evals: 11
eval_episodes: 100
eval_epsilon: 0.02
eval_max_episode_steps: 1000
max_episode_steps: 1000   # the training episodes' time limit, replacing the envs' own
grid:
  algo: [dqn, dbrm]
  env: [Acrobot-v1, MountainCar-v0]
  noise_level: [0.0]
  seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
hyperparams:
  dqn:   # onpolicy.yml's: the thesis's settings
    learning_rate: 5.0e-4
    buffer_size: 50000
    learning_starts: 1000
    batch_size: 32
    gamma: 0.99
    train_freq: 1
    gradient_steps: 1
    target_update_interval: 500
    exploration_fraction: 1.0
    exploration_initial_eps: 0.1
    exploration_final_eps: 0.02
    policy_kwargs: {net_arch: [64, 64], activation_fn: tanh}
  dbrm: {}   # the thesis's settings (a spec's DBRM runs are built on THESIS_HYPERPARAMS, not on the class defaults)
